"""FMU slave: Adaptive backstepping controller (BPNN-tuned gains) with slip compensation.

Thin wrapper: every variable comes from `components.controller.Controller`; see fmus/README.md.
"""

from components.controller import Controller
from fmus._slave import BlockSlave


class ControllerSlave(BlockSlave):
    block_class = Controller
