"""SimResult.to_dataframe: the same table as timeseries.csv, one block per robot for a batch."""

from __future__ import annotations

import builtins
import io

import numpy as np
import pytest

import nonholo as nh
from testdeps import require

pd = require("pandas")


def _torque_run(q0: object) -> nh.SimResult:
    plant = nh.Platform(nh.PlatformParams())
    ctrl = nh.controllers.Backstepping(nh.controllers.VelocityGain(), model=plant, k4=10.0)
    return nh.simulate(plant, ctrl, nh.references.Circle(), q0=q0, t_final=1.0, dt=0.05)


def test_dataframe_equals_timeseries_csv() -> None:
    res = _torque_run((-1.0, -1.0, 0.0))
    df = res.to_dataframe()
    csv = pd.read_csv(io.StringIO(res.timeseries_csv()))
    assert list(df.columns) == list(csv.columns)
    assert {"t", "x", "y", "theta", "v", "w", "tau1", "tau2", "e1", "e2", "e3"} <= set(df.columns)
    assert len(df) == res.t.size
    # the CSV keeps 10 significant digits; the frame keeps every bit
    np.testing.assert_allclose(df.to_numpy(), csv.to_numpy(), rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(df["theta"].to_numpy(), res.q[:, 2])
    np.testing.assert_array_equal(df["e2"].to_numpy(), res.e[:, 1])


def test_batch_has_robot_column_in_csv_order() -> None:
    q0 = np.array([[-1.0, -1.0, 0.0], [0.5, -0.5, 0.3], [0.0, 1.0, -0.2]])
    res = _torque_run(q0)
    df = res.to_dataframe()
    csv = pd.read_csv(io.StringIO(res.timeseries_csv()))
    assert list(df.columns) == list(csv.columns) and df.columns[0] == "robot"
    assert len(df) == 3 * res.t.size
    np.testing.assert_allclose(df.to_numpy(), csv.to_numpy(), rtol=1e-9, atol=1e-12)
    robot2 = df[df["robot"] == 2]
    np.testing.assert_array_equal(robot2["x"].to_numpy(), res.q[2, :, 0])
    np.testing.assert_array_equal(robot2["t"].to_numpy(), res.t)


@pytest.mark.slow
def test_kinematic_run_has_no_torque_columns() -> None:
    res = nh.simulate(
        nh.KinematicPlatform(),
        nh.controllers.VelocityGain(),
        nh.references.Circle(),
        q0=(-1.0, -1.0, 0.0),
        t_final=0.5,
        dt=0.05,
    )
    df = res.to_dataframe()
    assert not {"tau1", "tau2", "energy"} & set(df.columns)


def test_missing_pandas_is_one_clear_import_error(monkeypatch: pytest.MonkeyPatch) -> None:
    res = _torque_run((-1.0, -1.0, 0.0))
    real_import = builtins.__import__

    def no_pandas(name: str, *args: object, **kwargs: object) -> object:
        if name == "pandas" or name.startswith("pandas."):
            raise ImportError("No module named 'pandas'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_pandas)
    with pytest.raises(
        ImportError, match=r"to_dataframe needs pandas: pip install 'nonholo\[pandas\]'"
    ):
        res.to_dataframe()
