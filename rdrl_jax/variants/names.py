"""The paper's variant-name grammar: ``<source>-<usage>-<pretrain>-<mixer>``.

Rainbow-DemoRL (Bhatt, Chou, Atanasov) sorts demonstration-augmented RL into three strategies:

* **A** (direct data sampling): an offline data *source* (``demos`` or ``rollout`` of the pretrained
  policy) used by *prefill* (symmetric offline/online replay, as RLPD) and/or an auxiliary BC loss (*auxbc*);
* **B** (pretraining): offline ``bc``, ``cql-h``, ``cql-rho``, ``calql`` or ``mcq`` initialisation;
* **C** (control priors): an action *mixer* ``ibrl``, ``cheq`` or ``resrl`` (residual RL).

``none-none-none-none`` is plain SAC. Components themselves contain hyphens (``prefill-auxbc``,
``cql-rho``), so names are parsed by matching the known tokens, never by splitting on ``-``.

Validity rules (they give exactly the paper's 119 combinations):

1. source ``none`` if and only if usage ``none`` (data is used iff it exists);
2. source ``rollout`` requires a pretraining method (the rollouts come from the pretrained policy);
3. ``resrl`` is never combined with ``bc`` pretraining;
4. ``cheq`` with a data source only with pretraining ``none``.

The name grammar only; configs are built from it in ``rdrl_jax.variants``.
"""

from __future__ import annotations

import difflib
import functools
import itertools
from typing import NamedTuple

SOURCES = ("none", "demos", "rollout")
USAGES = ("none", "prefill", "auxbc", "prefill-auxbc")
PRETRAINS = ("none", "bc", "cql-h", "cql-rho", "calql", "mcq")
MIXERS = ("none", "ibrl", "cheq", "resrl")
SAC = "none-none-none-none"

_USAGE_FLAGS = {"none": (False, False), "prefill": (True, False), "auxbc": (False, True), "prefill-auxbc": (True, True)}


class Variant(NamedTuple):
    """One point of the grammar; immutable and hashable. Build with :func:`parse` or directly."""

    source: str = "none"
    prefill: bool = False
    auxbc: bool = False
    pretrain: str = "none"
    mixer: str = "none"

    @property
    def usage(self) -> str:
        return {flags: u for u, flags in _USAGE_FLAGS.items()}[(bool(self.prefill), bool(self.auxbc))]

    @property
    def name(self) -> str:
        return f"{self.source}-{self.usage}-{self.pretrain}-{self.mixer}"

    @property
    def strategies(self) -> frozenset[str]:
        """Subset of {"A", "B", "C"}: A if a data source is used, B if pretrained, C if mixed."""
        return frozenset(
            s
            for s, on in (("A", self.source != "none"), ("B", self.pretrain != "none"), ("C", self.mixer != "none"))
            if on
        )

    def problems(self) -> list[str]:
        """Why this combination is not one of the paper's variants (empty list if it is)."""
        out = []
        for field, value, allowed in (
            ("source", self.source, SOURCES),
            ("pretrain", self.pretrain, PRETRAINS),
            ("mixer", self.mixer, MIXERS),
        ):
            if value not in allowed:
                out.append(f"unknown {field} {value!r} (valid: {', '.join(allowed)})")
        if out:
            return out
        if (self.source == "none") != (self.usage == "none"):
            out.append("source 'none' if and only if usage 'none'")
        if self.source == "rollout" and self.pretrain == "none":
            out.append("source 'rollout' needs a pretraining method")
        if self.mixer == "resrl" and self.pretrain == "bc":
            out.append("mixer 'resrl' is never combined with pretraining 'bc'")
        if self.mixer == "cheq" and self.source != "none" and self.pretrain != "none":
            out.append("mixer 'cheq' with a data source only with pretraining 'none'")
        return out

    @property
    def valid(self) -> bool:
        return not self.problems()


@functools.cache
def _grammar() -> dict[str, Variant]:
    """Every name the token grammar can spell (valid or not) -> its Variant. Token-joins are unique."""
    table = {}
    for s, u, p, m in itertools.product(SOURCES, USAGES, PRETRAINS, MIXERS):
        v = Variant(s, *_USAGE_FLAGS[u], p, m)
        assert v.name not in table, v.name
        table[v.name] = v
    return table


@functools.cache
def _valid() -> tuple[Variant, ...]:
    return tuple(v for v in _grammar().values() if v.valid)


def all_variants() -> list[Variant]:
    """The paper's 119 variants, in grammar order (source, usage, pretrain, mixer); SAC first."""
    return list(_valid())


def is_valid(name: str) -> bool:
    v = _grammar().get(name.strip().lower())
    return v is not None and v.valid


def parse(name: str) -> Variant:
    """Parse a variant name; raise ``ValueError`` naming the problem and the nearest valid names."""
    key = name.strip().lower()
    v = _grammar().get(key)
    reason = "unknown variant name" if v is None else "; ".join(v.problems())
    if v is not None and not reason:
        return v
    near = difflib.get_close_matches(key, [x.name for x in _valid()], n=5, cutoff=0.5)
    hint = f"; nearest valid: {', '.join(near)}" if near else ""
    raise ValueError(
        f"invalid variant {name!r}: {reason} (form <source>-<usage>-<pretrain>-<mixer>, "
        f"source {'|'.join(SOURCES)}, usage {'|'.join(USAGES)}, pretrain {'|'.join(PRETRAINS)}, "
        f"mixer {'|'.join(MIXERS)}){hint}"
    )
