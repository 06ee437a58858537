"""``robot = "klipper"``: steps timed by a Klipper-flashed microcontroller (docs/klipper.md).

``codec`` (the wire format), ``transport`` (sequence numbers and
retransmission), ``clocksync`` (host time and MCU ticks) and ``settings``
are pure and import nothing beyond the standard library; ``driver`` imports
pyserial (the ``halfstep[klipper]`` extra) only when it opens the port.
"""
