"""`--help` shows the value each params-backed flag takes now: "Adversarial rounds (train.iterations) [now: 150]".

A flag is backed by a key when its help names it as "(section.key)" (or "(section.key; ...)"; sgf_cli.cli.flag
writes it so), the section and key exist in sgf_cli.config, and the flag defaults to None (not given: the params
file's value, as every such flag is declared). Only when help is rendered are the values read, through
config.Params itself (so the dataclass defaults, params.yaml, --params and --set given on the same command line,
and the coercion are the command's own); a params file that is missing gives the built-in defaults, one that
cannot be read gives them too, as "[default: X]", with a note saying why. Nothing here imports torch.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer
from typer.core import TyperCommand, TyperGroup

if TYPE_CHECKING:  # the class _ShowsParams is mixed into: typer's own copy of click's Command
    from typer._click.core import Command as _MixedInto
else:
    _MixedInto = object

KEY_IN_HELP = re.compile(r"\((?P<section>[a-z_]+)\.(?P<key>[a-z_][a-z0-9_]*)(?=[);])[^()]*\)")
_ARGS = "_sgf_help_args"  # the Context attribute holding the command's own arguments, for --params / --set


def annotate(help_text: str, at: int, value: str) -> str:
    """The help with ` value` inserted at `at`, the end of its "(section.key)" mention."""
    return f"{help_text[:at]} {value}{help_text[at:]}"


def format_value(value: Any) -> str:
    """A value as it would be written in params.yaml."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if value == "":
        return "''"
    return str(value)


def backed_options(command: Any) -> list[tuple[Any, str, str, int]]:
    """(option, section, key, where the mention ends in its help) for every flag of the command that stands for
    a params key. (Typer carries its own copy of click: options are told by their kind, not by click's class.)"""
    from sgf_cli.config import SECTIONS

    out = []
    for param in command.params:
        if (getattr(param, "param_type_name", None) != "option" or not getattr(param, "help", None)
                or param.required or param.default is not None):
            continue
        for m in KEY_IN_HELP.finditer(param.help):
            if m["section"] in SECTIONS and m["key"] in SECTIONS[m["section"]].__dataclass_fields__:
                out.append((param, m["section"], m["key"], m.end()))
                break
    return out


def _given(command: Any, ctx: Any) -> tuple[Path | None, list[str]]:
    """The --params and --set of this command's own arguments (help is eager: they are not converted yet),
    re-read with the command's own parser, which invokes nothing."""
    args = getattr(ctx, _ARGS, None)
    if not args:
        return None, []
    try:
        opts, _, _ = command.make_parser(ctx).parse_args(args=list(args))
    except Exception:  # noqa: BLE001 -- a bad command line fails on its own, after or instead of help
        return None, []
    params, sets = opts.get("params"), opts.get("set_")
    return (Path(params) if isinstance(params, str) else None), [s for s in (sets or []) if isinstance(s, str)]


def current_values(sections: set[str], params: Path | None,
                   sets: list[str]) -> tuple[dict[str, tuple[Any, str]], str | None]:
    """Each section's config now and its label ("now", or "default" where the params file or --set could not
    be used and the built-in defaults stand in), and the first such error. Each section is read on its own,
    so a bad key in one leaves the others "now"."""
    from sgf_cli.config import SECTIONS, Params, params_path, read_params

    now: dict[str, tuple[Any, str]] = {}
    note: str | None = None
    try:
        data, label = read_params(params_path(params)), "now"
    except Exception as e:  # noqa: BLE001 -- help must render whatever the file holds
        data, label, note = {}, "default", str(e)
    for section in sorted(sections):
        cls, own = SECTIONS[section], tuple(s for s in sets if s.startswith(f"{section}."))
        try:
            now[section] = Params({section: data.get(section)}, own).section(cls), label
        except Exception as e:  # noqa: BLE001
            note = note or str(e)
            now[section] = Params().section(cls), "default"
    return now, note


class _ShowsParams(_MixedInto):
    """Mixed into typer's command and group: render help with every backed flag's current value."""

    def parse_args(self, ctx: Any, args: list[str]) -> list[str]:
        setattr(ctx, _ARGS, list(args))
        return super().parse_args(ctx, args)

    def format_help(self, ctx: Any, formatter: Any) -> None:
        try:
            backed = backed_options(self)
        except Exception:  # noqa: BLE001
            backed = []
        if not backed:
            return super().format_help(ctx, formatter)
        saved = [(opt, opt.help) for opt, *_ in backed]
        saved_epilog = self.epilog
        try:
            self._annotate(ctx, backed)
        except Exception:  # noqa: BLE001 -- then the plain help
            for opt, text in saved:
                opt.help = text
        try:
            return super().format_help(ctx, formatter)
        finally:  # the command object outlives this help (in-process callers, tests)
            for opt, text in saved:
                opt.help = text
            self.epilog = saved_epilog

    def _annotate(self, ctx: Any, backed: list[tuple[Any, str, str, int]]) -> None:
        now, note = current_values({s for _, s, *_ in backed}, *_given(self, ctx))
        escape = _escaper(self)
        for opt, section, key, at in backed:
            if section in now:
                cfg, label = now[section]
                opt.help = annotate(opt.help, at, escape(f"[{label}: {format_value(getattr(cfg, key))}]"))
        if note:
            line = escape(f"The params could not be read ({note}); flags marked [default: ...] show the built-in "
                          "defaults instead.")
            self.epilog = f"{self.epilog}\n\n{line}" if self.epilog else line


def _escaper(command: Any):
    """Rich markup would take "[now: 150]" for a style: escape it when help is rendered as rich markup."""
    from typer import core

    if core.HAS_RICH and getattr(command, "rich_markup_mode", None) == "rich":
        from rich.markup import escape

        return escape
    return lambda text: text


class ParamsHelpCommand(_ShowsParams, TyperCommand):
    pass


class ParamsHelpGroup(_ShowsParams, TyperGroup):
    pass


class Typer(typer.Typer):
    """typer.Typer whose commands (and itself, as a group) show the params' current values in --help."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("cls", ParamsHelpGroup)
        super().__init__(*args, **kwargs)

    def command(self, name: str | None = None, *, cls: type[TyperCommand] | None = None, **kwargs: Any):
        return super().command(name, cls=cls or ParamsHelpCommand, **kwargs)
