"""FMU slave: Soft-switching sliding mode observer of track slip.

Thin wrapper: every variable comes from `components.observer.Observer`; see fmus/README.md.
"""

from components.observer import Observer
from fmus._slave import BlockSlave


class ObserverSlave(BlockSlave):
    block_class = Observer
