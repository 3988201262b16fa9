"""FMU slave: Tracked robot kinematics with track slip and slip-rotation.

Thin wrapper: every variable comes from `components.plant.Plant`; see fmus/README.md.
"""

from components.plant import Plant
from fmus._slave import BlockSlave


class PlantSlave(BlockSlave):
    block_class = Plant
