"""firmware_link: the serial protocol between the host and the robot base.

The wire format (COBS frames with a CRC), the host driver behind ``open_link(url)``, the
simulated base that speaks the same protocol, and the reference C firmware. Imports nothing
from `models` or `robot`.
"""
