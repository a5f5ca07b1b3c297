"""The methods sgf compares and what their names mean: one place for the config, the stages and the reports.

A method is an algorithm with a symmetry variant. `none` learns from the original demos; `normal` from their
D4 images (SGDA); `sad` adds the symmetry-aware discriminator loss (SGDA + SAD: the paper's S- method). bc,
behaviour cloning, is the reference: it has no discriminator, so no `sad`.
"""

from __future__ import annotations

ADVERSARIAL = ("ma-gail", "ma-airl")
ALGOS = (*ADVERSARIAL, "bc")
VARIANTS = ("none", "normal", "sad")
VARIANT_FLAGS = {"none": (False, False), "normal": (True, False), "sad": (True, True)}  # (sgda, sad)
_NAMES = {flags: name for name, flags in VARIANT_FLAGS.items()} | {(False, True): "sad-only"}


def variant_of(sgda: bool, sad: bool) -> str:
    return _NAMES[(bool(sgda), bool(sad))]


def has_variant(algo: str, variant: str) -> bool:
    return not (algo == "bc" and variant == "sad")


def method_label(algo: str, variant: str) -> str:
    """The paper's names: 'MA-AIRL' (none), 'S-MA-AIRL' (SGDA + SAD), 'MA-AIRL + SGDA' (normal); 'BC'."""
    base = algo.upper()
    if variant == "sad":
        return f"S-{base}"
    if variant == "normal":
        return f"{base} + SGDA"
    return base if variant == "none" else f"{base} ({variant})"
