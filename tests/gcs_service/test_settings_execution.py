"""The execution's settings are declared once (`settings.ExecutionSettings`): the service's
`Settings` and the backend's `ExecutionConfig` both take them from there, with the same names
and defaults, from the same `GCS_*` variables; the heartbeat threshold is the MAVLink edge's."""

from __future__ import annotations

import pytest
from pydantic import SecretStr, ValidationError

from gcs_service.execution import ExecutionConfig
from gcs_service.settings import ExecutionSettings, Settings
from mavlink_edge.heartbeat import HEARTBEAT_LOST_S


def test_every_execution_setting_reaches_the_config(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("GCS_HEARTBEAT_TIMEOUT_S", "5.5")
    monkeypatch.setenv("GCS_SETPOINT_RATE_HZ", "25")
    monkeypatch.setenv("GCS_MAVLINK_SYSTEM_ID", "200")
    monkeypatch.setenv("GCS_YAW_MODE", "travel")
    monkeypatch.setenv("GCS_VEHICLE_OFFSETS_NED_M", '{"uav_0": [1, 2, 3]}')
    monkeypatch.setenv("GCS_MAVLINK_SIGNING_KEY", "a-signing-secret")
    s = Settings(instance="station-a", time_scale=4.0)
    cfg = ExecutionConfig.from_settings(s)
    for name in ExecutionSettings.model_fields:
        assert getattr(cfg, name) == getattr(s, name), name
    assert (cfg.heartbeat_timeout_s, cfg.setpoint_rate_hz, cfg.mavlink_system_id) == \
        (5.5, 25.0, 200)
    assert cfg.yaw_mode == "travel" and cfg.time_scale == 4.0
    assert cfg.vehicle_offsets_ned_m == {"uav_0": (1.0, 2.0, 3.0)}
    assert cfg.signing_secret == "a-signing-secret" and cfg.instance == "station-a"


def test_one_declaration_of_each_field_and_default() -> None:
    shared = set(ExecutionSettings.model_fields)
    own = set(ExecutionConfig.model_fields) - shared
    # the config's own knobs are not settings (`instance` is the service's, passed in)
    assert own & set(Settings.model_fields) == {"instance"}
    assert shared <= set(Settings.model_fields)
    for name in shared:  # inherited, not redeclared: the very same field
        assert ExecutionConfig.model_fields[name].default == \
            Settings.model_fields[name].default, name
    assert ExecutionConfig().heartbeat_timeout_s == Settings().heartbeat_timeout_s \
        == HEARTBEAT_LOST_S == 3.0
    assert ExecutionConfig().signing_secret is None


def test_a_bad_or_unknown_knob_is_refused_naming_it() -> None:
    with pytest.raises(ValidationError) as bad:
        ExecutionConfig(setpoint_rate_hz=500.0)
    assert bad.value.errors()[0]["loc"] == ("setpoint_rate_hz",)
    with pytest.raises(ValidationError) as unknown:
        ExecutionConfig(rate_hz=20.0)  # type: ignore[call-arg]
    assert unknown.value.errors()[0]["loc"] == ("rate_hz",)
    cfg = ExecutionConfig(mavlink_signing_key=SecretStr("k" * 8))
    assert cfg.signing_secret == "k" * 8
