"""The [uncertainty] table: paths, distributions, per-sample seeds and every bad-input message."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest
from scipy import stats

from nonholo.exceptions import ScenarioError
from nonholo.uncertainty import parse_uncertainty, sample_raw, sample_sequence

RAW = {
    "platform": {"mass": 10.0, "inertia": 5.0},
    "reference": {"type": "circle"},
    "controller": {"k1": 2.0, "model": {"inertia": 4.0}},
    "disturbance": {"kind": "constant", "amplitude": [1.0, 0.0]},
    "initial": {"q": [-1.0, -1.0, 0.0]},
    "sensor": {"seed": 3},
}


def draws(spec: dict, n: int, seed: int = 0) -> np.ndarray:
    (u,) = parse_uncertainty({"platform.mass": spec}, RAW)
    return np.array([sample_raw(RAW, (u,), sample_sequence(seed, k))[1][u.path] for k in range(n)])


N = 2000
# Kolmogorov-Smirnov critical value at alpha = 0.001 for n samples (asymptotic: 1.949 / sqrt(n))
D_CRIT = 1.949 / np.sqrt(N)


def test_uniform_draws_follow_their_distribution() -> None:
    x = draws({"dist": "uniform", "low": 7.0, "high": 13.0}, N)
    assert x.min() >= 7.0 and x.max() < 13.0
    assert stats.kstest(x, stats.uniform(7.0, 6.0).cdf).statistic < D_CRIT


def test_normal_draws_follow_their_distribution() -> None:
    x = draws({"dist": "normal", "mean": 10.0, "std": 0.5}, N)
    assert stats.kstest(x, stats.norm(10.0, 0.5).cdf).statistic < D_CRIT
    # the sample mean is within 4 standard errors of the mean
    assert abs(x.mean() - 10.0) < 4 * 0.5 / np.sqrt(N)


@pytest.mark.slow
def test_truncnorm_draws_follow_their_distribution_and_bounds() -> None:
    x = draws({"dist": "truncnorm", "mean": 10.0, "std": 2.0, "low": 9.0, "high": 14.0}, N)
    assert x.min() >= 9.0 and x.max() <= 14.0
    law = stats.truncnorm((9.0 - 10.0) / 2.0, (14.0 - 10.0) / 2.0, loc=10.0, scale=2.0)
    assert stats.kstest(x, law.cdf).statistic < D_CRIT
    # far in the upper tail (mass 2.9e-7) the inverse CDF still lands inside the interval
    tail = draws({"dist": "truncnorm", "mean": 0.0, "std": 1.0, "low": 5.0, "high": 6.0}, 200)
    assert tail.min() >= 5.0 and tail.max() <= 6.0
    assert np.median(tail) < 5.3  # the density falls like exp(-x^2/2) from x = 5


def test_relative_scale_multiplies_the_nominal() -> None:
    x = draws({"dist": "uniform", "low": -0.3, "high": 0.3, "scale": "relative"}, N)
    # nominal 10 kg: value = 10 (1 + U(-0.3, 0.3)) = U(7, 13)
    assert x.min() >= 7.0 and x.max() <= 13.0
    assert stats.kstest(x, stats.uniform(7.0, 6.0).cdf).statistic < D_CRIT


def test_sample_sequence_is_the_spawned_child_whatever_n() -> None:
    for n in (6, 50):
        child = np.random.SeedSequence(7).spawn(n)[5]
        mine = sample_sequence(7, 5)
        assert np.array_equal(child.generate_state(4), mine.generate_state(4))
        assert mine.spawn_key == (5,) and mine.entropy == 7


def test_each_key_has_its_own_stream() -> None:
    mass = {"dist": "normal", "mean": 10.0, "std": 1.0}
    one = parse_uncertainty({"platform.mass": mass}, RAW)
    two = parse_uncertainty(
        {"initial.q[2]": {"dist": "normal", "mean": 0, "std": 1}, "platform.mass": mass}, RAW
    )
    for k in range(5):
        a = sample_raw(RAW, one, sample_sequence(0, k))[1]["platform.mass"]
        b = sample_raw(RAW, two, sample_sequence(0, k))[1]["platform.mass"]
        assert a == b


def test_sampled_content_replaces_only_the_uncertain_values() -> None:
    u = parse_uncertainty(
        {
            "initial.q[2]": {"dist": "uniform", "low": -0.5, "high": 0.5},
            "controller.model.inertia": {"dist": "normal", "mean": 4.0, "std": 0.1},
            "sensor.seed": {"dist": "seed"},
        },
        RAW,
    )
    raw, values = sample_raw(RAW, u, sample_sequence(1, 0))
    assert (
        raw["initial"]["q"][:2] == [-1.0, -1.0] and raw["initial"]["q"][2] == values["initial.q[2]"]
    )
    assert raw["controller"]["model"]["inertia"] == values["controller.model.inertia"]
    assert raw["controller"]["k1"] == 2.0 and RAW["initial"]["q"][2] == 0.0  # input untouched
    seeds = [sample_raw(RAW, u, sample_sequence(1, k))[1]["sensor.seed"] for k in range(20)]
    assert all(isinstance(s, int) and 0 <= s < 2**32 for s in seeds)
    assert len(set(seeds)) == 20
    assert seeds[0] == values["sensor.seed"]


def test_dotted_sub_tables_read_like_quoted_paths() -> None:
    quoted = tomllib.loads(
        '[uncertainty]\n"platform.mass" = { dist = "normal", mean = 10, std = 1 }\n'
    )
    dotted = tomllib.loads(
        '[uncertainty]\nplatform.mass = { dist = "normal", mean = 10, std = 1 }\n'
    )
    assert quoted != dotted  # TOML makes the dotted one a sub-table
    assert parse_uncertainty(quoted["uncertainty"], RAW) == parse_uncertainty(
        dotted["uncertainty"], RAW
    )


@pytest.mark.parametrize(
    ("path", "spec", "message"),
    [
        ("platform.mas", {"dist": "normal", "mean": 1, "std": 1}, "has no key 'platform.mas'"),
        ("initial.q", {"dist": "normal", "mean": 1, "std": 1}, "not a number, index it"),
        ("initial.q[3]", {"dist": "normal", "mean": 1, "std": 1}, "index 3 is out of range"),
        ("platform.mass[0]", {"dist": "normal", "mean": 1, "std": 1}, "is not a list"),
        ("reference.type", {"dist": "normal", "mean": 1, "std": 1}, "holds 'circle' there"),
        ("platform..mass", {"dist": "normal", "mean": 1, "std": 1}, "not a path"),
        ("platform.mass", {"dist": "gamma", "a": 1}, "dist = 'gamma': must be one of"),
        ("platform.mass", {"low": 1, "high": 2}, "dist = None: must be one of"),
        (
            "platform.mass",
            {"dist": "uniform", "low": 13.0, "high": 7.0},
            "low = 13.0 >= high = 7.0",
        ),
        ("platform.mass", {"dist": "uniform", "low": 7.0, "high": 7.0}, "must be low < high"),
        ("platform.mass", {"dist": "normal", "mean": 10.0, "std": 0.0}, "std = 0.0: must be > 0"),
        ("platform.mass", {"dist": "normal", "mean": 10.0, "std": -1}, "std = -1.0: must be > 0"),
        ("platform.mass", {"dist": "normal", "mean": 10.0}, "needs std"),
        (
            "platform.mass",
            {"dist": "normal", "mean": "a", "std": 1},
            "mean = 'a': must be a finite",
        ),
        ("platform.mass", {"dist": "normal", "mean": 1, "std": 1, "low": 0}, "unknown key 'low'"),
        ("platform.mass", {"dist": "normal", "mean": 1, "std": 1, "scale": "log"}, "scale = 'log'"),
        (
            "platform.mass",
            {"dist": "truncnorm", "mean": 0.0, "std": 1.0, "low": 9.0, "high": 10.0},
            "holds probability 1.13e-19",
        ),
        (
            "platform.mass",
            {"dist": "truncnorm", "mean": 0.0, "std": 1.0, "low": 1.0, "high": 0.5},
            "low = 1.0 >= high = 0.5",
        ),
        ("platform.mass", {"dist": "seed"}, "needs a whole number in the scenario file"),
        ("sensor.seed", {"dist": "seed", "low": 1}, "unknown key 'low'"),
        ("montecarlo.block", {"dist": "seed"}, "describes the run"),
        ("platform.mass", 3.0, "must be an inline table"),
        (
            "initial.q[2]",  # 0.0 in the file: 0 (1 + x) = 0 for every draw
            {"dist": "uniform", "low": -0.3, "high": 0.3, "scale": "relative"},
            "scale = 'relative' of the file's value 0.0 is 0.0 for every draw: use scale = "
            "'absolute'",
        ),
    ],
)
def test_bad_entries_name_the_key_the_value_and_the_rule(
    path: str, spec: object, message: str
) -> None:
    raw = {**RAW, "montecarlo": {"block": 4}}
    with pytest.raises(ScenarioError, match=r"x.toml: \[uncertainty\]") as info:
        parse_uncertainty({path: spec}, raw, "x.toml")
    assert message in str(info.value)
    assert repr(path) in str(info.value)
    assert "\n" not in str(info.value)


def test_the_same_value_twice_and_a_non_table_are_refused() -> None:
    spec = {"dist": "normal", "mean": 0, "std": 1}
    with pytest.raises(ScenarioError, match=r"the same value as 'initial.q\[2\]'"):
        parse_uncertainty({"initial.q[2]": spec, "initial.q[02]": spec}, RAW)
    with pytest.raises(ScenarioError, match=r"\[uncertainty\] must be a table, not list"):
        parse_uncertainty([1], RAW)
