"""FMU slave: Reference trajectory (line-arc-line or user segments).

Thin wrapper: every variable comes from `components.trajectory.Reference`; see fmus/README.md.
"""

from components.trajectory import Reference
from fmus._slave import BlockSlave


class ReferenceSlave(BlockSlave):
    block_class = Reference
