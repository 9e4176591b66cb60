"""A sweep's spec (validation, every bad key named) and its samples (the same seed, the same plants)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from fjrc_controller.experiment.sweep import load_spec, spec_from_document
from fjrc_controller.experiment.sweep.sampling import all_tasks, draw_samples
from fjrc_controller.experiment.sweep.variables import Catalogue
from fjrc_msgs_bridge.parameters import ParameterError
from fjrc_sim.simulator import Simulator

UNIFORM = {"distribution": "uniform", "low": 0.7, "high": 1.3}


DROP = object()  # a key document() leaves out


def document(**changes) -> dict:
    base = {
        "laws": ["ct_hinf", "pd_gravity"],
        "sampler": "sobol",
        "samples": 16,
        "seed": 3,
        "parameters": {
            "link_mass_scale.link_2": dict(UNIFORM),
            "payload_mass_kg": {**UNIFORM, "low": 0.0, "high": 165.0},
        },
    }
    base.update(changes)
    return {key: value for key, value in base.items() if value is not DROP}


def with_parameter(name: str, entry: dict, **changes) -> dict:
    return document(parameters={name: entry}, **changes)


@pytest.mark.parametrize("name", ["smoke", "paper_30_percent", "mass_x_stiffness_grid"])
def test_the_shipped_specs_load(name):
    spec = load_spec(name)
    assert spec.runs == spec.samples * len(spec.laws) * len(spec.conditions) > 0


def test_the_paper_spec_is_the_paper_s_uncertainty():
    spec = load_spec("paper_30_percent")
    assert spec.samples == 1000 and spec.sampler == "sobol" and spec.seed == 1
    assert spec.laws == ("ct_hinf", "ct_rigid", "pd_gravity", "singular_perturbation")
    varied = {name: (d.kind, d.low, d.high) for name, d in spec.parameters.items()}
    for i in range(1, 7):
        assert varied[f"link_mass_scale.link_{i}"] == ("uniform", 0.7, 1.3)
        assert varied[f"stiffness_scale.joint_{i}"] == ("uniform", 0.7, 1.3)
    assert varied["payload_mass_kg"] == ("uniform", 0.0, 165.0)
    assert len(varied) == 13


@pytest.mark.parametrize(
    "doc, match",
    [
        (document(sampels=16), r"unknown key\(s\) sampels"),
        (document(laws=["ct_hinfinity"]), r"'laws': unknown law 'ct_hinfinity'"),
        (document(laws=["no_such_package.laws:Law"]), r"no module named 'no_such_package'"),
        (document(laws=[]), r"'laws' must be a non-empty list"),
        (document(laws=["ct_hinf", "ct_hinf"]), r"'laws' must be a non-empty list of distinct"),
        (document(conditions=["practical"]), r"'practical': sweeps run the ideal condition only"),
        (document(conditions=["on_the_moon"]), r"unknown condition 'on_the_moon'"),
        (document(sampler="halton"), r"'sampler' must be one of"),
        (document(samples=0), r"'samples' must be >= 1"),
        (document(samples="many"), r"'samples' must be an integer"),
        (document(seed=DROP), r"missing parameter 'seed'"),
        (document(seed=-1), r"'seed' must be >= 0"),
        (document(duration_s=-1.0), r"'duration_s' must be > 0"),
        (document(scenario="no_such_scenario"), r"'scenario': no scenario 'no_such_scenario'"),
        (document(parameters={}), r"'parameters' must be a non-empty mapping"),
        (
            with_parameter("link_mass_scale.link_9", UNIFORM),
            r"'parameters.link_mass_scale.link_9': not a parameter",
        ),
        (
            with_parameter("payload_mass", UNIFORM),
            r"'parameters.payload_mass': not a parameter a sweep varies",
        ),
        (
            with_parameter("link_mass_scale.link_2", {**UNIFORM, "low": 1.3, "high": 0.7}),
            r"'low' \(1.3\) must be below",
        ),
        (
            with_parameter("stiffness_scale.joint_2", {**UNIFORM, "low": 0.0}),
            r"a stiffness scale must lie in \(0, inf\)",
        ),
        (
            with_parameter("payload_mass_kg", {**UNIFORM, "low": 0.0, "high": 250.0}),
            r"payload mass .* must lie in",
        ),
        (
            with_parameter("payload_mass_kg", {**UNIFORM, "low": -5.0, "high": 100.0}),
            r"payload mass .* must lie in",
        ),
        (with_parameter("link_mass_scale.link_2", {**UNIFORM, "low": "small"}), r"'low' must be a number"),
        (
            with_parameter("link_mass_scale.link_2", {**UNIFORM, "distribution": "gaussian"}),
            r"'distribution' must be one of",
        ),
        (with_parameter("link_mass_scale.link_2", {**UNIFORM, "hihg": 1.3}), r"unknown parameter\(s\) hihg"),
        (
            with_parameter("link_mass_scale.link_2", {**UNIFORM, "distribution": "normal"}),
            r"missing parameter 'mean'",
        ),
        (
            with_parameter(
                "link_mass_scale.link_2", {**UNIFORM, "distribution": "normal", "mean": 1.0, "std": 0.0}
            ),
            r"'std' must be > 0",
        ),
        (
            with_parameter(
                "link_mass_scale.link_2", {**UNIFORM, "distribution": "normal", "mean": 2.0, "std": 0.1}
            ),
            r"'mean' \(2\) must lie in \[low, high\]",
        ),
        (
            with_parameter("damping_scale.joint_1", {**UNIFORM, "distribution": "log_uniform", "low": 0.0}),
            r"needs 'low' > 0",
        ),
        (with_parameter("link_mass_scale.link_2", {**UNIFORM, "points": 5}), r"'points' is for a grid"),
        (
            with_parameter("link_mass_scale", {**UNIFORM, "points": 3}, sampler="grid"),
            r"a grid has the product",
        ),
        (
            {"laws": ["ct_hinf"], "sampler": "grid", "parameters": {"link_mass_scale": dict(UNIFORM)}},
            r"missing parameter 'points'",
        ),
        (
            {
                "laws": ["ct_hinf"],
                "sampler": "grid",
                "parameters": {"link_mass_scale": {**UNIFORM, "points": 1}},
            },
            r"'points' must be >= 2",
        ),
        (
            {
                "laws": ["ct_hinf"],
                "sampler": "grid",
                "parameters": {
                    "stiffness_scale": {
                        "distribution": "normal",
                        "mean": 1,
                        "std": 0.1,
                        "low": 0.7,
                        "high": 1.3,
                    }
                },
            },
            r"a grid takes uniform or log_uniform parameters, not normal",
        ),
        (
            document(parameters={"link_mass_scale.joint_2": UNIFORM, "link_mass_scale.link_2": UNIFORM}),
            r"given twice",
        ),
        (
            document(parameters={"stiffness_scale": UNIFORM, "stiffness_scale.joint_3": UNIFORM}),
            r"'stiffness_scale' scales every entry: it cannot be sampled with \['stiffness_scale.joint_3'\]",
        ),
        (document(overrides={"plant": {}}), r"'overrides': unknown node\(s\) \['plant'\]"),
        (
            document(overrides={"simulator": {"substep": 4}}),
            r"'overrides.simulator'.*unknown parameter\(s\) substep",
        ),
        (
            document(overrides={"simulator": {"substeps": -1}}),
            r"'overrides.simulator'.*'substeps' must be >= 0",
        ),
        (
            document(overrides={"controller": {"ct_hinf.lambda_1": 5.0}}),
            r"the controller has no parameter 'ct_hinf.lambda_1'",
        ),
        (
            document(overrides={"controller": {"ct_hinf.lambda1_per_s": -5.0}}),
            r"'overrides.controller'.*lambda1_per_s",
        ),
        (
            document(overrides={"trajectory": {"start_delay": 0.1}}),
            r"the trajectory node has no parameter 'start_delay'",
        ),
        (
            document(overrides={"trajectory": {"start_delay_s": 0.0}}),
            r"'overrides.trajectory'.*'start_delay_s' must be > 0",
        ),
    ],
)
def test_a_bad_spec_is_refused_with_what_is_wrong_named(doc, match):
    with pytest.raises(ParameterError, match=match):
        spec_from_document(doc, source="sweep spec test.yaml")


def test_a_missing_spec_names_the_shipped_ones():
    with pytest.raises(ParameterError, match=r"no sweep spec 'no_such_sweep'.*shipped: .*smoke"):
        load_spec("no_such_sweep")


def test_nested_and_joint_names_are_the_canonical_ones():
    nested = spec_from_document(
        document(
            parameters={"link_mass_scale": {"joint_2": UNIFORM}, "stiffness_scale": {"joint_5": UNIFORM}}
        )
    )
    assert list(nested.parameters) == ["link_mass_scale.link_2", "stiffness_scale.joint_5"]


def test_the_same_seed_gives_the_same_plants_and_another_seed_others():
    for sampler in ("sobol", "lhs"):
        first = draw_samples(spec_from_document(document(sampler=sampler)))
        again = draw_samples(spec_from_document(document(sampler=sampler)))
        other = draw_samples(spec_from_document(document(sampler=sampler, seed=4)))
        assert first == again  # every value equal, bit for bit
        assert all(a != b for a, b in zip(first, other))
    tasks = all_tasks(spec_from_document(document()))
    assert [task.key for task in tasks[:4]] == [
        (0, "ideal", "ct_hinf"),
        (0, "ideal", "pd_gravity"),
        (1, "ideal", "ct_hinf"),
        (1, "ideal", "pd_gravity"),
    ]
    assert tasks[0].values == tasks[1].values  # a plant is run with every law


@pytest.mark.parametrize("sampler", ["sobol", "lhs"])
def test_each_parameter_s_samples_fill_its_range_one_per_stratum(sampler):
    """Scrambled Sobol' (2^k points) and Latin hypercube points put exactly one point in each of n
    equal slices of every dimension; uniform values keep that in [low, high]."""
    n = 64
    spec = spec_from_document(document(sampler=sampler, samples=n))
    samples = draw_samples(spec)
    for name, distribution in spec.parameters.items():
        values = np.array([sample[name] for sample in samples])
        assert values.min() >= distribution.low and values.max() <= distribution.high
        strata = np.floor((values - distribution.low) / (distribution.high - distribution.low) * n).astype(
            int
        )
        assert sorted(strata) == list(range(n)), name


def test_a_normal_is_truncated_to_its_bounds_and_centred_on_its_mean():
    normal = {"distribution": "normal", "mean": 1.0, "std": 0.2, "low": 0.7, "high": 1.5}
    spec = spec_from_document(document(samples=1024, parameters={"stiffness_scale.joint_2": normal}))
    values = np.array([sample["stiffness_scale.joint_2"] for sample in draw_samples(spec)])
    assert values.min() >= 0.7 and values.max() <= 1.5
    assert 0.7 in np.round(values, 1) or values.min() < 0.75  # the tails reach the bounds
    # the mean of N(1, 0.2) truncated to [0.7, 1.5]: mu + sigma (phi(a) - phi(b)) / (Phi(b) - Phi(a))
    from scipy.stats import truncnorm

    expected = truncnorm.mean((0.7 - 1.0) / 0.2, (1.5 - 1.0) / 0.2, loc=1.0, scale=0.2)
    assert abs(values.mean() - expected) < 4 * 0.2 / np.sqrt(values.size)
    assert (values == 0.7).sum() <= 1 and (values == 1.5).sum() <= 1  # not clipped onto the bounds


def test_a_log_uniform_is_uniform_in_the_logarithm():
    log = {"distribution": "log_uniform", "low": 0.5, "high": 2.0}
    spec = spec_from_document(document(samples=64, parameters={"path_speed_scale": log}))
    values = np.log(np.array([sample["path_speed_scale"] for sample in draw_samples(spec)]))
    strata = np.floor((values - np.log(0.5)) / (np.log(2.0) - np.log(0.5)) * 64).astype(int)
    assert sorted(strata) == list(range(64))


def test_a_grid_covers_each_combination_of_its_points_once():
    spec = spec_from_document(
        {
            "laws": ["pd_gravity"],
            "sampler": "grid",
            "parameters": {
                "link_mass_scale": {**UNIFORM, "points": 7},
                "path_speed_scale": {"distribution": "log_uniform", "low": 0.5, "high": 2.0, "points": 3},
            },
        }
    )
    samples = draw_samples(spec)
    assert spec.samples == len(samples) == 21
    masses = [0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3]  # to 12 digits: the values a scenario writes
    speeds = [0.5, 1.0, 2.0]
    assert [(s["link_mass_scale"], s["path_speed_scale"]) for s in samples] == list(
        itertools.product(masses, speeds)
    )


def test_sampled_values_become_the_simulated_plant_and_the_rest_stays_the_scenario_s():
    catalogue = Catalogue(Simulator.from_files().robot)
    base = Simulator.from_files(overrides={"plant.stiffness_scale": [0.9] * 6}).config.plant
    values = {"link_mass_scale.link_2": 1.2, "stiffness_scale.joint_5": 1.1, "payload_com_offset_m.z": 0.05}
    overrides = catalogue.plant_overrides(values, base)
    assert overrides["plant.link_inertia_scale"] == [1.0, 1.2, 1.0, 1.0, 1.0, 1.0]
    assert overrides["plant.stiffness_scale"] == [0.9, 0.9, 0.9, 0.9, 1.1, 0.9]
    assert overrides["plant.payload_com_offset_m"] == [0.0, 0.0, 0.05]
    assert overrides["plant.payload_mass_kg"] == base.payload_mass_kg == 165.0
    simulator = Simulator.from_files(overrides=overrides)
    np.testing.assert_array_equal(simulator.config.plant.link_inertia_scale, [1.0, 1.2, 1.0, 1.0, 1.0, 1.0])
    every = catalogue.plant_overrides({"link_mass_scale": 0.8, "damping_scale": 0.5}, base)
    assert every["plant.link_inertia_scale"] == [0.8] * 6 and every["plant.damping_scale"] == [0.5] * 6
