"""Property tests (hypothesis) of parameter coercion: the params loader (sgf_cli.config: _coerce, build,
parse_sets, Params) and the task registry's constants (get_task, make_task).

Every key of every section is enumerated from SECTIONS and its type hints, and every task constant from
TASKS and its dataclass fields, so a new section, key or task is covered without a line here. For each:
a value of the right type round-trips (ints for floats, integral floats for ints), a value of a wrong type
raises SgfError (TaskParamError for get_task) whose message starts with the key, and for `Params` the
layers take precedence as documented: defaults < params.yaml < --set < flags.
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
import typing
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st
from property_support import TASK_NAMES, props

from sgf_cli.config import SECTIONS, Params, TaskConfig, _coerce, build, make_task, parse_sets
from sgf_cli.envs import TASKS, TaskParamError, get_task
from sgf_cli.errors import SgfError

# -- the keys, from SECTIONS ------------------------------------------------------------------------------


def _hint(hint: Any) -> Any:
    if typing.get_origin(hint) in (typing.Union, __import__("types").UnionType):
        return [a for a in typing.get_args(hint) if a is not type(None)][0]
    return hint


KEYS = [(section, f.name, _hint(typing.get_type_hints(cls)[f.name]))
        for section, cls in SECTIONS.items() for f in dataclasses.fields(cls)]
HINTS = {(s, k): h for s, k, h in KEYS}
SCALAR_KEYS = [k for k in KEYS if k[2] in (bool, int, float, str)]
# A key's range (its field's metadata), None where it has none.
RANGES = {(s, k): SECTIONS[s].__dataclass_fields__[k].metadata["range"] for s, k, _ in KEYS}
# Keys without a range, in sections without cross-field checks (their own __post_init__): any value of the right
# type must be accepted as is.
FREE_SECTIONS = {s for s, cls in SECTIONS.items() if "__post_init__" not in vars(cls)}
FREE_SCALAR_KEYS = [k for k in SCALAR_KEYS if k[0] in FREE_SECTIONS and RANGES[k[:2]] is None]
RANGED_KEYS = [k for k in SCALAR_KEYS if RANGES[k[:2]] is not None]


def _kind(hint: Any) -> Any:
    origin = typing.get_origin(hint)
    return origin if origin in (list, dict) else hint


# Integers of any size a YAML file can spell, the float range's edges included.
BIG_INTS = st.integers(-(10**400), 10**400) | st.sampled_from([2**53 + 1, 2**1023, 2**1024, -(2**1024)])
FINITE = st.floats(allow_nan=False, allow_infinity=False)
TEXT = st.text(max_size=12)
NON_INTEGRAL = st.tuples(st.integers(-(10**9), 10**9), st.floats(0.01, 0.99)).map(sum)  # no filter needed


def right_values(hint: Any) -> st.SearchStrategy[Any]:
    kind = _kind(hint)
    if kind is bool:
        return st.booleans()
    if kind is int:
        return st.integers() | BIG_INTS | st.integers(-(2**60), 2**60).map(float)  # integral floats too
    if kind is float:
        return FINITE | st.integers(-(2**62), 2**62)
    if kind is str:
        return TEXT
    if kind is list:
        args = typing.get_args(hint)
        return st.lists(right_values(args[0]) if args else st.integers(), max_size=4)
    if kind is dict:
        return st.dictionaries(TEXT, st.integers() | TEXT, max_size=3)
    raise AssertionError(f"no strategy for {hint}")


def expected(hint: Any, value: Any) -> Any:
    kind = _kind(hint)
    if kind is int:
        return int(value)
    if kind is float:
        return float(value)
    if kind is list:
        args = typing.get_args(hint)
        return [expected(args[0], v) for v in value] if args else value
    return value


def wrong_values(hint: Any) -> st.SearchStrategy[Any]:
    kind = _kind(hint)
    others = {
        bool: st.integers() | FINITE | TEXT | st.lists(st.booleans(), max_size=2),
        int: st.booleans() | NON_INTEGRAL | st.sampled_from([math.inf, -math.inf, math.nan]) | TEXT,
        float: st.booleans() | TEXT | st.sampled_from([math.inf, -math.inf, math.nan]) | st.lists(FINITE, max_size=2),
        str: st.integers() | FINITE | st.booleans() | st.lists(TEXT, max_size=2),
        list: st.integers() | TEXT | st.dictionaries(TEXT, st.integers(), max_size=2) | st.booleans(),
        dict: st.integers() | TEXT | st.lists(st.integers(), max_size=2) | st.booleans(),
    }[kind]
    if kind is list and typing.get_args(hint):  # a list with one element of the wrong type
        inner = typing.get_args(hint)[0]
        others = others | st.tuples(st.lists(right_values(inner), max_size=2), wrong_values(inner),
                                    st.lists(right_values(inner), max_size=2)).map(lambda t: [*t[0], t[1], *t[2]])
    return others


def _bad_key(hint: Any, key: str, value: Any) -> str:
    """The key the message must name: the list element's where one element is wrong."""
    if isinstance(value, list) and _kind(hint) is list and typing.get_args(hint):
        inner = typing.get_args(hint)[0]
        for i, v in enumerate(value):
            try:
                _coerce("x", inner, v)
            except SgfError:
                return f"{key}[{i}]"
    return key


# -- _coerce ---------------------------------------------------------------------------------------------


def every_key(values: Any, keys: list = KEYS) -> st.SearchStrategy[dict]:
    """One value for every key at once: each example covers every key of every section."""
    return st.fixed_dictionaries({(s, k): values(h) for s, k, h in keys})


@props(40)
@given(every_key(right_values))
def test_right_types_round_trip_through_coerce(values):
    for (section, key), value in values.items():
        hint = HINTS[section, key]
        got = _coerce(f"{section}.{key}", hint, value)
        want = expected(hint, value)
        assert got == want and type(got) is type(want), f"{section}.{key}: {value!r} -> {got!r}"


@props(40)
@given(every_key(lambda h: wrong_values(h) | st.none()))
def test_wrong_types_raise_naming_the_key(values):
    for (section, key), value in values.items():
        hint, name = HINTS[section, key], f"{section}.{key}"
        with pytest.raises(SgfError) as e:
            _coerce(name, hint, value)
        assert str(e.value).startswith(f"{_bad_key(hint, name, value)}: expected"), str(e.value)
        if value is not None:  # build checks the same way, before any cross-field check (None there: unset)
            with pytest.raises(SgfError) as e:
                build(SECTIONS[section], section, {key: value})
            assert str(e.value).startswith(f"{_bad_key(hint, name, value)}: expected"), str(e.value)


FLOAT_KEYS = [k for k in KEYS if k[2] is float]


@props(20)
@given(st.sampled_from(FLOAT_KEYS), st.integers(2**1024, 10**400) | st.integers(-(10**400), -(2**1024)))
def test_ints_beyond_the_float_range_raise_naming_the_key(key, value):
    """Found by this file: `lr: 1` followed by 400 zeros in params.yaml (YAML reads an int) made
    math.isfinite raise OverflowError, a traceback instead of the one-line error naming the key. Fixed in
    _coerce; checked here directly and through a params file."""
    section, name, hint = key
    with pytest.raises(SgfError, match=f"^{section}.{name}: expected a finite number"):
        _coerce(f"{section}.{name}", hint, value)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "params.yaml"
        path.write_text(f"{section}:\n  {name}: {value}\n")
        with pytest.raises(SgfError, match=f"^{section}.{name}: expected a finite number"):
            Params.read(path)


# -- build, parse_sets, Params ---------------------------------------------------------------------------


def _section_values(section: str, values: Any) -> st.SearchStrategy[dict]:
    """A value, or nothing (None), for every scalar key of the section."""
    return st.fixed_dictionaries({k: st.none() | values(h) for s, k, h in FREE_SCALAR_KEYS if s == section})


def _small(hint: Any) -> st.SearchStrategy[Any]:
    """Right values that every layer can carry: ints a float holds, ASCII text (a params file or a shell)."""
    kind = _kind(hint)
    if kind is int:
        return st.integers(-(2**60), 2**60) | st.integers(-(2**50), 2**50).map(float)
    if kind is str:
        return st.text(st.characters(min_codepoint=32, max_codepoint=126), max_size=12)
    return right_values(hint)


@pytest.mark.parametrize("section", sorted(FREE_SECTIONS))
@props(30)
@given(data=st.data())
def test_build_keeps_right_values_and_leaves_the_rest_at_their_defaults(section, data):
    """build of a layer with any subset of the keys set: those keys hold their (coerced) values, the others
    (and the keys given as None, which means unset) their defaults."""
    values = data.draw(_section_values(section, _small), label="layer")
    cls = SECTIONS[section]
    cfg, default = build(cls, section, values), cls()
    for key, value in values.items():
        want = getattr(default, key) if value is None else expected(HINTS[section, key], value)
        assert getattr(cfg, key) == want, key


def _inside(hint: Any, r: Any) -> st.SearchStrategy[Any]:
    if r.choices:
        return st.sampled_from(r.choices)
    if hint is int:
        lo = None if r.lo is None else math.floor(r.lo) + 1 if r.open_lo else math.ceil(r.lo)
        hi = None if r.hi is None else math.ceil(r.hi) - 1 if r.open_hi else math.floor(r.hi)
        return st.integers(lo, hi)
    return st.floats(r.lo, r.hi, exclude_min=r.open_lo, exclude_max=r.open_hi, allow_nan=False,
                     allow_infinity=False)


def _outside(hint: Any, r: Any) -> st.SearchStrategy[Any]:
    if r.choices:
        return TEXT.filter(lambda t: t not in r.choices)
    number = st.integers() if hint is int else FINITE
    low = [] if r.lo is None else [number.filter(lambda v: v <= r.lo if r.open_lo else v < r.lo)]
    high = [] if r.hi is None else [number.filter(lambda v: v >= r.hi if r.open_hi else v > r.hi)]
    return st.one_of(*low, *high)


@pytest.mark.parametrize(("section", "key", "hint"), RANGED_KEYS, ids=[f"{s}.{k}" for s, k, _ in RANGED_KEYS])
@props(15)
@given(data=st.data())
def test_a_keys_range_keeps_what_lies_in_it_and_names_the_key_for_the_rest(section, key, hint, data):
    """Every key declared with a range (sgf_cli.config.param): a value inside is kept, one outside is a one-line
    error naming the key, from build as from any other way a section is made."""
    r, cls = RANGES[section, key], SECTIONS[section]
    inside = data.draw(_inside(hint, r), label="inside")
    assert getattr(build(cls, section, {key: inside}), key) == inside
    outside = data.draw(_outside(hint, r), label="outside")
    with pytest.raises(SgfError) as e:
        build(cls, section, {key: outside})
    assert str(e.value).startswith(f"{section}.{key}: "), str(e.value)
    with pytest.raises(SgfError, match=f"^{section}.{key}: "):
        cls(**{key: outside})


def yaml_scalar(value: Any) -> str:
    text = yaml.safe_dump(value, default_flow_style=True, width=math.inf, allow_unicode=True)
    return text[: -len("\n...\n")] if text.endswith("\n...\n") else text.rstrip("\n")


IDENT = st.from_regex(r"[a-z_][a-z0-9_]{0,8}", fullmatch=True)
SCALARS = st.booleans() | st.integers() | FINITE | st.text(st.characters(codec="utf-8",
                                                                         exclude_categories=("Cs", "Cc")), max_size=12)


@props(80)
@given(st.lists(IDENT, min_size=2, max_size=4), SCALARS)
def test_parse_sets_reads_back_any_scalar_at_any_depth(path, value):
    """section.key[.sub...]=VALUE, VALUE written as YAML, parses to the nested mapping holding VALUE."""
    item = f"{'.'.join(path)}={yaml_scalar(value)}"
    want: Any = value
    for part in reversed(path[1:]):
        want = {part: want}
    assert parse_sets([item]) == {path[0]: want}


@pytest.mark.parametrize("section", sorted(FREE_SECTIONS))
@props(15)
@given(data=st.data())
def test_load_layers_override_in_order(section, data):
    """defaults < params.yaml < --set < flags, for every scalar key, each layer holding any subset of them."""
    layers = [data.draw(_section_values(section, _small), label=layer) for layer in ("file", "set", "flag")]
    file_v, set_v, flag_v = ({k: v for k, v in layer.items() if v is not None} for layer in layers)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "params.yaml"
        path.write_text(yaml.safe_dump({section: file_v}))
        sets = [f"{section}.{k}={yaml_scalar(v)}" for k, v in set_v.items()]
        cfg = Params.read(path, sets).section(SECTIONS[section], **flag_v)
    default = SECTIONS[section]()
    for key in layers[0]:
        top = next((layer[key] for layer in (flag_v, set_v, file_v) if key in layer), None)
        want = getattr(default, key) if top is None else expected(HINTS[section, key], top)
        assert getattr(cfg, key) == want, key


# -- task constants, from the registry -------------------------------------------------------------------

TASK_KEYS = [(name, f.name, f.default) for name in TASK_NAMES for f in dataclasses.fields(TASKS[name])
             if isinstance(f.default, (int, float)) and not isinstance(f.default, bool)]


@pytest.mark.parametrize(("name", "key", "default"), TASK_KEYS, ids=[f"{n}.{k}" for n, k, _ in TASK_KEYS])
@props(10)
@given(data=st.data())
def test_task_constants_coerce_and_name_the_key(name, key, default, data):
    """The default in the other number type round-trips to the field's type; a non-number (or a
    non-integral value for an integer) raises naming the key, and make_task says task.KEY."""
    as_other = float(default) if isinstance(default, int) else (int(default) if float(default).is_integer()
                                                                  and math.isfinite(default) else default)
    got = get_task(name, **{key: as_other}).params()[key]
    assert got == default and type(got) is type(default)
    wrong = st.booleans() | TEXT | st.lists(st.integers(), max_size=2) | st.none()
    if isinstance(default, int):
        wrong = wrong | NON_INTEGRAL
    value = data.draw(wrong, label="wrong")
    with pytest.raises(TaskParamError) as e:
        get_task(name, **{key: value})
    assert str(e.value).startswith(f"{key}: "), str(e.value)
    if key != "n_agents":
        with pytest.raises(SgfError) as e:
            make_task(TaskConfig(name=name, n_agents=3, params={key: value}))
        assert str(e.value).startswith(f"task.{key}: "), str(e.value)


def test_task_constant_beyond_the_float_range():
    """The same overflow as _coerce's, in the registry: task.params: {arena: 1e400 spelled as an int}
    reached make_task as OverflowError (it catches only TaskParamError). get_task now reads it as inf,
    as _coerce does, and the task refuses it by name."""
    name, key = next((n, k) for n, k, d in TASK_KEYS if isinstance(d, float))
    with pytest.raises(SgfError, match=f"^task.{key}: "):
        make_task(TaskConfig(name=name, n_agents=3, params={key: 10**400}))
