"""Bad task parameters raise one clear error that names the parameter."""

from __future__ import annotations

import math

import pytest

from sgf_cli.envs import TaskParamError, get_task, make, parallel_env, task_from_params
from sgf_cli.symmetry import dihedral


def raises_naming(param: str):
    """The message starts with the parameter's name, as 'what: why'."""
    return pytest.raises(TaskParamError, match=rf"^{param}: ")


def test_unknown_task():
    with raises_naming("name") as err:
        get_task("herding")
    assert "herding" in str(err.value) and "rendezvous" in str(err.value)
    with raises_naming("name"):
        make("herding", num_envs=2)
    with raises_naming("name"):
        parallel_env("herding")


@pytest.mark.parametrize("n", [1, 0, -3])
def test_too_few_agents(task_name, n):
    with raises_naming("n_agents"):
        get_task(task_name, n_agents=n)


BAD_VALUES = [
    ("rendezvous", "r_c", -1.0), ("rendezvous", "r_c", 0), ("rendezvous", "v_max", -10), ("rendezvous", "arena", 0.0),
    ("pursuit", "r_o", -1), ("pursuit", "sense_radius", -5.0), ("pursuit", "capture_radius", 0.0),
    ("pursuit", "r_c", -1.0), ("vicsek", "r_v", -1.0), ("vicsek", "v0", 0.0), ("vicsek", "noise", -0.1),
    ("rendezvous", "damping", 1.0), ("pursuit", "init_half", 60.0), ("rendezvous", "max_steps", 0),
    ("rendezvous", "action_cost", -0.1), ("vicsek", "dt", -0.1), ("rendezvous", "r_c", math.inf),
    ("vicsek", "r_v", math.nan), ("formation", "radius", 0.0), ("formation", "radius", 50.0),
    ("formation", "r_c", -1.0),
]


@pytest.mark.parametrize("name,param,value", BAD_VALUES)
def test_out_of_range(name, param, value):
    with raises_naming(param):
        get_task(name, **{param: value})


def test_sense_radius_may_be_infinite():
    assert math.isinf(get_task("pursuit", sense_radius=math.inf).sense_radius)
    assert get_task("pursuit", sense_radius=30).sense_radius == 30.0


@pytest.mark.parametrize("name,param,value", [
    ("rendezvous", "n_agents", 2.5), ("rendezvous", "n_agents", "10"), ("rendezvous", "n_agents", True),
    ("pursuit", "max_steps", 10.5), ("vicsek", "r_v", "far"), ("vicsek", "r_v", None), ("pursuit", "r_o", True),
    ("rendezvous", "r_c", [40.0]),
])
def test_wrong_type(name, param, value):
    with raises_naming(param):
        get_task(name, **{param: value})


def test_numbers_are_coerced_to_the_declared_type():
    t = get_task("rendezvous", n_agents=4.0, r_c=30, max_steps=50.0)
    assert type(t.n_agents) is int and type(t.r_c) is float and type(t.max_steps) is int
    assert t.params()["r_c"] == 30.0


def test_unknown_parameter():
    with raises_naming("r_o") as err:
        get_task("rendezvous", r_o=20.0)
    assert "r_c" in str(err.value)  # lists the known ones
    with raises_naming("bogus"):
        task_from_params({"name": "vicsek", "bogus": 1})


def test_group_must_be_a_symmetry_of_the_task(task_name):
    task = get_task(task_name)
    for n in (1, 2, 4):
        group = dihedral(n)
        assert task.require_symmetry(group) is group
        # Its elements are elements of D4 (the subgroup with the same indexing convention).
        for m in group.matrices64:
            task.group.index_of(m)
    for n in (3, 8, 6):
        with raises_naming("group") as err:
            task.require_symmetry(dihedral(n))
        assert f"D{n}" in str(err.value) and "D4" in str(err.value)
    assert task.require_symmetry(dihedral(8), approximate=True) is dihedral(8)


def test_errors_are_value_errors():
    """Callers that catch ValueError (the CLI's SgfError is one too) see these."""
    assert issubclass(TaskParamError, ValueError)
