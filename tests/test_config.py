"""Config is checked when built; the messages name the field, the value and the range."""

import pytest

from common.config import METHODS, ControlConfig, FreshnessConfig, from_mapping, load_toml


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("d_at_m", -1.0, "TreeConfig.d_at_m = -1.0: must be in (0, 2] m"),
        ("theta_obs_deg", 90.0, "TreeConfig.theta_obs_deg = 90.0: must be in (0, 90) deg"),
        ("tau_per_m", float("nan"), "AvoidanceConfig.tau_per_m = nan: must be in (0, 1000] 1/m"),
        (
            "v_tcp_max_m_s",
            "fast",
            "TaskConfig.v_tcp_max_m_s = 'fast': must be a number in (0, 2] m/s",
        ),
        (
            "dq_limit_rad_s",
            (1.0,) * 5,
            "JointLimitsConfig.dq_limit_rad_s = (1.0, 1.0, 1.0, 1.0, 1.0): must be a tuple of 6 "
            "numbers",
        ),
        (
            "dq_limit_rad_s",
            (3.0,) * 6,
            "JointLimitsConfig.dq_limit_rad_s[0] = 3.0: must be in (0, 2.16] rad/s",
        ),
    ],
)
def test_bad_values_fail_with_a_message_naming_field_value_and_range(field, value, message):
    with pytest.raises(ValueError) as err:
        ControlConfig.of(**{field: value})
    assert str(err.value).startswith(message)


@pytest.mark.parametrize(
    "values, message",
    [
        (
            {"method": "tcp"},
            "ControlConfig.method = 'tcp': must be one of " + ", ".join(METHODS),
        ),
        (
            {"a_stop_rad_s2": (1.0,) * 6},
            "ArmDynamics.a_stop_rad_s2[0] = 1.0: must be at least a_comfort_rad_s2[0] = 2.5 "
            "rad/s^2 (a stop brakes at least as hard)",
        ),
        (
            {"theta_obs_deg": 80.0, "theta_band_deg": 10.0},
            "TreeConfig.theta_band_deg = 10.0: theta_obs_deg + theta_band_deg must be below "
            "90 deg (got 80.0 + 10.0)",
        ),
        (
            {"a_comfort_rad_s2": (50.0,) * 6, "a_stop_rad_s2": (50.0,) * 6},
            "ArmDynamics.a_comfort_rad_s2 = (50.0, 50.0, 50.0, 50.0, 50.0, 50.0): must be 6 "
            "numbers in (0, 40] rad/s^2",
        ),
        ({"d_at_band_m": -0.01}, "TreeConfig.d_at_band_m = -0.01: must be in [0, 0.5] m"),
        (
            {"freedrive_release_s": 11.0},
            "TreeConfig.freedrive_release_s = 11.0: must be in [0, 10] s",
        ),
        ({"command_hold_s": 0.0}, "JointLimitsConfig.command_hold_s = 0.0: must be in (0, 1] s"),
        ({"tree.nope": 1.0}, "TreeConfig.__init__() got an unexpected keyword argument 'nope'"),
        ({"nowhere.d_at_m": 1.0}, "ControlConfig: unknown group 'nowhere' in 'nowhere.d_at_m'"),
    ],
)
def test_new_fields_fail_with_a_message_naming_field_value_and_range(values, message):
    with pytest.raises((ValueError, TypeError)) as err:
        ControlConfig.of(**values)
    assert str(err.value) == message


def test_deactivation_must_exceed_activation():
    with pytest.raises(ValueError) as err:
        ControlConfig.of(d_act_m=0.2, d_dct_m=0.2)
    assert str(err.value) == (
        "TreeConfig.d_dct_m = 0.2: must be greater than d_act_m = 0.2 m "
        "(free-drive hysteresis, dDCT > dACT)"
    )


def test_a_field_is_named_by_its_group_or_alone_and_the_rest_is_kept():
    cfg = ControlConfig.of(d_at_m=0.3, **{"task.v_tcp_max_m_s": 0.1}, method="paper")
    assert (cfg.tree.d_at_m, cfg.task.v_tcp_max_m_s, cfg.method) == (0.3, 0.1, "paper")
    again = cfg.with_values(d_act_m=0.05)
    assert (again.tree.d_at_m, again.tree.d_act_m, again.task.v_tcp_max_m_s) == (0.3, 0.05, 0.1)
    with pytest.raises(ValueError, match="ControlConfig: unknown field 'd_at'"):
        ControlConfig.of(d_at=0.3)


def test_paper_defaults_and_presets():
    cfg = ControlConfig()
    assert (cfg.tree.d_at_m, cfg.tree.theta_obs_deg, cfg.tree.d_dct_m, cfg.task.v_tcp_max_m_s) == (
        0.2,
        45.0,
        0.2,
        0.2,
    )
    assert ControlConfig.calibration().tree.d_act_m == 0.05
    assert ControlConfig.evaluation().tree.d_act_m == 0.10
    assert cfg.method == "whole_arm_v"


def test_toml_tables_load_and_unknown_keys_are_named(tmp_path):
    path = tmp_path / "cell.toml"
    path.write_text(
        "[control]\nmethod = 'paper'\n[control.tree]\nd_at_m = 0.3\n"
        "[control.joints]\ndq_limit_rad_s = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]\n"
    )
    cfg = load_toml(path, ControlConfig, "control")
    assert cfg.tree.d_at_m == 0.3 and cfg.joints.dq_limit_rad_s == (1.0,) * 6
    assert cfg.method == "paper" and cfg.tree.d_act_m == 0.10  # the rest: defaults
    with pytest.raises(ValueError, match="ControlConfig: unknown field 'd_at'"):
        from_mapping(ControlConfig, {"d_at": 0.3})
    with pytest.raises(ValueError, match="TreeConfig: unknown field 'd_at'"):
        from_mapping(ControlConfig, {"tree": {"d_at": 0.3}})


# --- [freshness]: every staleness limit, declared once ----------------------------------------


@pytest.mark.parametrize(
    "values, message",
    [
        ({"hand_stale_s": 0.0}, "FreshnessConfig.hand_stale_s = 0.0: must be in (0, 10] s"),
        ({"watchdog_s": 2.0}, "FreshnessConfig.watchdog_s = 2.0: must be in (0, 1] s"),
        ({"missed_after_s": 0.0}, "FreshnessConfig.missed_after_s = 0.0: must be in (0, 600] s"),
        (
            {"mode_stale_s": "old"},
            "FreshnessConfig.mode_stale_s = 'old': must be a number in (0, 1] s",
        ),
        (
            {"controller_state_stale_s": 0.06},
            "FreshnessConfig.controller_state_stale_s = 0.06: must be at most state_stale_s = "
            "0.05 s (the controller's limit is the tighter)",
        ),
    ],
)
def test_a_bad_staleness_limit_is_named_with_its_range(values, message):
    with pytest.raises(ValueError) as err:
        FreshnessConfig(**values)
    assert str(err.value) == message


def test_the_defaults_are_the_limits_the_services_had():
    f = FreshnessConfig()
    assert (f.hand_stale_s, f.state_stale_s, f.controller_state_stale_s) == (0.05, 0.05, 0.02)
    assert (f.mode_stale_s, f.watchdog_s, f.observation_stale_s) == (0.05, 0.02, 0.05)
    assert (f.hung_after_s, f.launcher_hung_after_s) == (0.25, 0.08)
    assert f.missed_after_s == 10.0


def test_the_state_flag_moves_the_controllers_tighter_limit_with_it():
    f = FreshnessConfig()
    raised = f.with_flags(state_stale_s=0.2)
    assert (raised.state_stale_s, raised.controller_state_stale_s) == (0.2, 0.08)
    assert raised.controller_state_stale_s < raised.state_stale_s
    # the ratio is the table's own, and a limit given outright is kept
    g = FreshnessConfig(state_stale_s=0.1, controller_state_stale_s=0.05)
    assert g.with_flags(state_stale_s=0.3).controller_state_stale_s == 0.15
    kept = f.with_flags(state_stale_s=0.2, controller_state_stale_s=0.03)
    assert kept.controller_state_stale_s == 0.03
    assert f.with_flags(hand_stale_s=None, state_stale_s=None) == f  # None: left as it is
    with pytest.raises(ValueError, match=r"FreshnessConfig.state_stale_s = 0.0: must be in"):
        f.with_flags(state_stale_s=0.0)
