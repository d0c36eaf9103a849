"""Drivers for the bay's devices: the NT-ARS units on their serial lines and the gimbal on Modbus."""
