"""The asyncio real-time service: intake, retargeting, control, publishing, lifecycle."""
