"""The cell simulator: MuJoCo UR10 arms under velocity servo, and mocap hands."""

from services.sim.world import (
    CellSim,
    Contact,
    GroundTruth,
    RobotPlacement,
    SimConfig,
    bench_step,
)

__all__ = ["CellSim", "Contact", "GroundTruth", "RobotPlacement", "SimConfig", "bench_step"]
