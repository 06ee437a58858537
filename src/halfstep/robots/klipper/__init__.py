"""``robot = "klipper"``: steps timed by a Klipper-flashed microcontroller (docs/klipper.md).

One module per job (docs/klipper.md, section 9, "Inside the driver"):

- pure (no clock, no I/O; tests/robots/klipper/test_pure.py): ``codec``
  (the wire format), ``transport`` (sequence numbers and retransmission),
  ``clocksync`` (host time and MCU ticks) and ``fitting`` (a run's steps to
  ``queue_step`` commands), which import nothing beyond the standard
  library; ``settings``, ``runstate``, ``axis`` (each motor's runs and its
  stop state machine), ``endstop`` (its switch, and homing runs), ``feed``
  (its stepper and trsync on the MCU) and
  ``report`` (the runs over, the fault), which use the project's own types;
- the shell: ``hostclock`` (the one clock, and waiting on it), ``link`` (the
  serial port, which imports pyserial, the ``halfstep[klipper]`` extra, only
  when it opens it), ``connect`` (bringing the MCU up and configuring it)
  and ``driver`` (``KlipperRobot``, the ``Robot`` the step process sees).
"""
