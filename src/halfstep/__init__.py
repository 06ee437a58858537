"""halfstep: a backend for a six-motor stepper robot arm.

The packages are layered (see docs/architecture.md):

- ``halfstep.protocol``: the command language, pure.
- ``halfstep.engine``: the instruction chain and motion plan, pure, in integer
  nanoseconds with time passed in.
- around them, the shell: ``halfstep.config``, ``halfstep.cli`` and, as they
  come, the step clock, robot drivers and servers.
"""

__version__ = "0.1.0"
