"""``robot = "avr"``: halfstep's own AVR firmware for ULN2003 arms (docs/firmware.md).

``firmware`` finds the C sources (shipped as ``halfstep/firmware/avr``),
builds the ELF and the simavr harness and runs avrdude; ``[avr]`` is read by
the configuration (``halfstep.config.avr``); ``link`` is the port and the
handshake (the Klipper codec, transport and clock sync, imported); ``chunks``
fits a run's steps to the board's ``queue_run`` chunks; ``driver`` is the plan
on top. Only ``link`` imports pyserial, when it opens the port.
"""
