"""The planning library: geometry in, geometry out (local ENU metres); no I/O, no asyncio."""
