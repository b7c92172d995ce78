"""xsens device: codec, driver (host side) and emulator (device side)."""
