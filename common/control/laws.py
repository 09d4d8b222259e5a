"""Every control law by name: the one lookup that `ControlConfig.method` goes through.

whole_arm        every link guarded, one QP, hands taken as still
paper            the paper's TCP law, eqs. (1)–(16)
apf_radial       the paper's law with radial repulsion only (a classic APF)
stop_at_dat      position control, braked to zero while a hand is within dAT
ssm              position control slowed by ISO/TS 15066 speed and separation monitoring
whole_arm_v      the whole-arm law with the hands' velocities (common/control/moving.py; the default)
whole_arm_v_ssm  that, inside the speed and separation monitor
"""

from __future__ import annotations

from common.config import ControlConfig
from common.control.baselines import PositionLaw, RadialAPFLaw, StopAtDATLaw
from common.control.law import Law
from common.control.moving import MovingHandsLaw
from common.control.paper import PaperLaw
from common.control.ssm import SSMLayer
from common.control.whole_arm import WholeArmLaw

LAWS: dict[str, Law] = {
    law.name: law
    for law in (
        WholeArmLaw(),
        PaperLaw(),
        RadialAPFLaw(),
        StopAtDATLaw(),
        SSMLayer(PositionLaw(), "ssm"),
        MovingHandsLaw(),
        SSMLayer(MovingHandsLaw(), "whole_arm_v_ssm"),
    )
}  # in the order of config.METHODS, which names them


def law_for(cfg: ControlConfig) -> Law:
    """The law `cfg.method` names (the config has checked that it is one of METHODS)."""
    return LAWS[cfg.method]


__all__ = ["LAWS", "law_for"]
