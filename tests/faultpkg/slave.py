from faultpkg import FaultyPlant
from fmus._slave import BlockSlave


class FaultyPlantSlave(BlockSlave):
    block_class = FaultyPlant

    def do_step(self, current_time, step_size):
        block = self._block
        if (block is not None and block.params["fault_kind"] == "discard"
                and current_time >= block.params["fault_time"] - 1e-9):
            return False  # pythonfmu: fmi2Discard
        return super().do_step(current_time, step_size)
