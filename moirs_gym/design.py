"""Compositions: genes, designs, the paper's notation and design vector, and the assembly rules."""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from moirs_gym.errors import InputError
from moirs_gym.library import Library, load_library
from moirs_gym.limits import is_int, shown


class DesignError(InputError):
    """A composition that breaks the notation or an assembly rule.

    Attributes:
        rule: short name of the broken rule (e.g. ``"first-variant"``, ``"link"``).
        index: 1-based index of the offending module, or None when the rule concerns the whole arm.
    """

    def __init__(self, rule: str, message: str, index: int | None = None) -> None:
        where = f"module {index}: " if index is not None else ""
        super().__init__(f"{where}{message} [rule: {rule}]")
        self.rule = rule
        self.index = index
        self.message = message

    def __reduce__(self) -> tuple[type[DesignError], tuple[str, str, int | None]]:  # picklable for workers' reports
        return type(self), (self.rule, self.message, self.index)


@dataclass(frozen=True, order=True)
class Gene:
    """One joint module: variant (H/L), modular unit (1-4), twist angle in degrees, link or None."""

    variant: str
    unit: int
    twist: int = 0
    link: str | None = None

    def __post_init__(self) -> None:
        # Types only, and a fast path for plain ints (genes are made by the thousand); the library's
        # values are validate()'s.
        if not (type(self.unit) is int and type(self.twist) is int and type(self.variant) is str):
            self._check_types()
        if not (self.link is None or type(self.link) is str):
            raise DesignError("gene", f"link: expected a link name or None, got {self.link!r}")
        # Hashed once: every Design hashes its genes, and the encodings look genes up by the thousand.
        # The value is the generated one's (the fields' tuple), so sets and dicts order as before.
        object.__setattr__(self, "_hash", hash((self.variant, self.unit, self.twist, self.link)))

    def _check_types(self) -> None:
        if not isinstance(self.variant, str):
            raise DesignError("gene", f"variant: expected a string, got {self.variant!r}")
        for name, kind in (("unit", "an integer"), ("twist", "an integer (degrees)")):
            value = getattr(self, name)
            if not is_int(value):
                raise DesignError("gene", f"{name}: expected {kind}, got {value!r}")
            object.__setattr__(self, name, int(value))  # a numpy integer prints and hashes as an int

    def __hash__(self) -> int:
        return self._hash

    def __reduce__(self) -> tuple[type[Gene], tuple[str, int, int, str | None]]:
        # Rebuilt (and re-hashed) where it is unpickled: str hashes differ per process.
        return type(self), (self.variant, self.unit, self.twist, self.link)

    def format(self) -> str:
        """The gene in the paper's notation, e.g. ``H4(-45,S2)`` (a zero twist and no link are left out)."""
        args = [str(self.twist)] if self.twist != 0 else []
        if self.link is not None:
            args.append(self.link)
        return f"{self.variant}{self.unit}" + (f"({','.join(args)})" if args else "")


# ASCII only: \d and \w also match other scripts' digits (int("९०") == 90), which the notation does not have.
_GENE_RE = re.compile(r"^(?P<v>[A-Za-z]+)(?P<u>[0-9]+)(?:\((?P<args>[^()]*)\))?$")
_TWIST_RE = re.compile(r"[+-]?[0-9]+")
_LINK_RE = re.compile(r"[A-Za-z][A-Za-z0-9_]*")
# int() refuses more than 4300 digits (leading zeros count); no unit or twist of the library has 10.
_MAX_DIGITS = 9


def _number(digits: str, what: str, token: str, index: int) -> int:
    sign, magnitude = digits[0] if digits[0] in "+-" else "", digits.lstrip("+-").lstrip("0") or "0"
    if len(magnitude) > _MAX_DIGITS:
        raise DesignError(
            what, f"{what} {shown(digits)} of {shown(token)}: more than {_MAX_DIGITS} digits, not in the library", index
        )
    return int(sign + magnitude)


def _parse_gene(token: str, index: int) -> Gene:
    m = _GENE_RE.match(token.strip())
    if not m:
        raise DesignError("syntax", f"cannot read {shown(token)}; expected e.g. H1, H4(-45,S2), L3(S1)", index)
    args = [] if m["args"] is None else [a.strip() for a in m["args"].split(",")]
    if args == [""]:
        raise DesignError(
            "syntax", f"empty brackets in {shown(token)}; leave them out when there is no twist or link", index
        )
    twist, link, seen_twist = 0, None, False
    for arg in args:
        if not arg:
            raise DesignError("syntax", f"empty argument in {shown(token)} (a stray comma?)", index)
        if not seen_twist and _TWIST_RE.fullmatch(arg):
            twist, seen_twist = _number(arg, "twist", token, index), True
        elif link is None and _LINK_RE.fullmatch(arg):
            link = arg.upper()
        else:
            ascii_only = "" if arg.isascii() else " (the notation is ASCII: digits 0-9)"
            raise DesignError("syntax", f"cannot read argument {shown(arg)} of {shown(token)}{ascii_only}", index)
    return Gene(variant=m["v"].upper(), unit=_number(m["u"], "unit", token, index), twist=twist, link=link)


def _whole(c: object) -> bool:
    """Whether ``c`` is a whole number (an int, or a float or numpy number without a fraction)."""
    try:
        return not isinstance(c, bool | np.bool_ | str | bytes) and math.isfinite(c) and c == int(c)
    except (TypeError, ValueError, OverflowError):
        return False


@dataclass(frozen=True)
class Design:
    """A composition: a sequence of genes, base first. Immutable and hashable (used as a cache key)."""

    genes: tuple[Gene, ...]

    def __post_init__(self) -> None:
        if not isinstance(self.genes, tuple):  # a list of genes is fine; the design keeps a tuple
            object.__setattr__(self, "genes", tuple(self.genes))
        if not all(isinstance(g, Gene) for g in self.genes):
            bad = next(g for g in self.genes if not isinstance(g, Gene))
            raise DesignError("gene", f"expected Gene objects, got {bad!r}; Design.parse reads the notation")
        # A GA hashes each design dozens of times (archive look-ups, sets of bred children): hash the
        # genes once, not every field of every gene per look-up (~8 % of a GA run's time before).
        object.__setattr__(self, "_hash", hash(self.genes))

    def __hash__(self) -> int:
        return self._hash

    def __reduce__(self) -> tuple[type[Design], tuple[tuple[Gene, ...]]]:
        # Rebuilt (and re-hashed) where it is unpickled: str hashes differ per process.
        return type(self), (self.genes,)

    @classmethod
    def of_genes(cls, genes: tuple[Gene, ...]) -> Design:
        """The design of a tuple of :class:`Gene` objects, without the constructor's type checks: for the hot
        paths that build designs from genes they hold by the thousand (a beam search's neighbourhoods)."""
        design = object.__new__(cls)
        object.__setattr__(design, "genes", genes)
        object.__setattr__(design, "_hash", hash(genes))
        return design

    @property
    def dof(self) -> int:
        """Degrees of freedom: one revolute joint per module."""
        return len(self.genes)

    @classmethod
    def parse(cls, text: str, validate: bool = True, conventional_only: bool = False) -> Design:
        """Read the paper's notation extended with links, e.g. ``H1-H4(-45,S2)-H3(45,C2)``."""
        if not isinstance(text, str) or not text.strip():
            raise DesignError("syntax", f"empty composition {shown(text)}")
        # Split on the dashes between modules, not on the minus sign of a twist inside brackets.
        tokens, depth, current = [], 0, ""
        for ch in text.strip():
            depth += ch == "("
            depth -= ch == ")"
            if ch == "-" and depth == 0:
                tokens.append(current)
                current = ""
            else:
                current += ch
        tokens.append(current)
        design = cls(tuple(_parse_gene(t, i + 1) for i, t in enumerate(tokens)))
        if validate:
            design.validate(conventional_only=conventional_only)
        return design

    def format(self) -> str:
        """The design in the paper's notation, its genes joined by dashes (what :meth:`parse` reads)."""
        return "-".join(g.format() for g in self.genes)

    def __str__(self) -> str:
        return self.format()

    def to_vector(self, library: Library | None = None) -> list[int]:
        """The paper's design vector x = [n, {v, u, alpha, l}_1 ... {v, u, alpha, l}_n].

        Codes: v is the variant's index in the rules' order (H=0, L=1), u the unit number, alpha the
        twist in degrees, l 0 for no link or 1 + the link's index in the library (S1=1 ... C2=4).
        """
        lib = library or load_library()
        variants, links = list(lib.rules.order), list(lib.links)
        x = [self.dof]
        for g in self.genes:
            x += [variants.index(g.variant), g.unit, g.twist, 0 if g.link is None else 1 + links.index(g.link)]
        return x

    @classmethod
    def from_vector(cls, x: Sequence[int], library: Library | None = None, validate: bool = True) -> Design:
        """Inverse of :meth:`to_vector`; entries past the first 4n + 1 (a fixed-length chromosome's inactive
        gene slots) are ignored, though they must be whole numbers too."""
        lib = library or load_library()
        variants, links = list(lib.rules.order), list(lib.links)
        if isinstance(x, str | bytes) or len(x) < 1:
            raise DesignError("vector", f"expected a sequence of whole numbers, got {x!r}"[:200])
        # int() would cut 3.9 to 3 and -45.7 to -45, and fails on NaN, inf and text
        bad = next((c for c in x if not _whole(c)), None)
        if bad is not None:
            raise DesignError("vector", f"expected whole numbers, got {bad!r}")
        n = int(x[0])
        if not lib.rules.dof_min <= n <= lib.rules.dof_max:
            raise DesignError("vector", f"n = {n} DoF; a design has {lib.rules.dof_min}..{lib.rules.dof_max}")
        if len(x) < 1 + 4 * n:
            raise DesignError("vector", f"n = {n} needs {1 + 4 * n} numbers (n, then 4 per gene), got {len(x)}")
        genes = []
        for i in range(n):
            v, u, a, lk = (int(c) for c in x[1 + 4 * i : 5 + 4 * i])
            if not 0 <= v < len(variants):
                raise DesignError("vector", f"variant code {v} not in 0..{len(variants) - 1}", i + 1)
            if not 0 <= lk <= len(links):
                raise DesignError("vector", f"link code {lk} not in 0..{len(links)}", i + 1)
            genes.append(Gene(variants[v], u, a, None if lk == 0 else links[lk - 1]))
        design = cls(tuple(genes))
        if validate:
            design.validate(library=lib)
        return design

    def validate(self, conventional_only: bool = False, library: Library | None = None) -> Design:
        """Raise :class:`DesignError` naming the first broken rule; return self when valid."""
        lib = library or load_library()
        for i in range(self.dof):
            check_gene(self.genes[:i], self.genes[i], conventional_only, lib)
        check_complete(self.genes, lib)
        return self

    def is_valid(self, conventional_only: bool = False) -> bool:
        """Whether the design obeys the library's rules (:meth:`validate` without the error)."""
        try:
            self.validate(conventional_only)
        except DesignError:
            return False
        return True


def check_gene(
    prefix: Sequence[Gene], gene: Gene, conventional_only: bool = False, library: Library | None = None
) -> None:
    """Raise :class:`DesignError` if ``gene`` may not be appended to the modules ``prefix``.

    These are the rules a partial design can already break; the environment's action mask uses them.
    """
    lib = library or load_library()
    rules, index = lib.rules, len(prefix) + 1
    if gene.variant not in lib.variants:
        expected = sorted(lib.variants)
        raise DesignError("variant", f"unknown variant {shown(gene.variant)}; expected one of {expected}", index)
    if gene.unit not in lib.units:
        raise DesignError("unit", f"unit {gene.unit} not in {sorted(lib.units)}", index)
    if gene.twist not in lib.twist_angles_deg:
        raise DesignError("twist", f"twist {gene.twist} deg not in {list(lib.twist_angles_deg)}", index)
    if conventional_only and gene.twist != 0:
        raise DesignError("conventional-only", f"twist {gene.twist} deg but only 0 is allowed", index)
    unit = lib.units[gene.unit]
    if unit.has_link and gene.link is None:
        raise DesignError("link", f"unit {gene.unit} carries a link; give one of {list(lib.links)}", index)
    if not unit.has_link and gene.link is not None:
        raise DesignError("link", f"unit {gene.unit} carries no link, got {shown(gene.link)}", index)
    if gene.link is not None and gene.link not in lib.links:
        raise DesignError("link", f"unknown link {shown(gene.link)}; expected one of {list(lib.links)}", index)
    if index > rules.dof_max:
        raise DesignError("dof", f"more than {rules.dof_max} modules", index)
    if index == 1 and gene.variant != rules.first_variant:
        raise DesignError("first-variant", f"the first module must be {rules.first_variant}, got {gene.variant}", index)
    if prefix and rules.order.index(gene.variant) < rules.order.index(prefix[-1].variant):
        raise DesignError("variant-order", f"{gene.variant} may not follow {prefix[-1].variant}", index)
    count = 1 + sum(g.variant == gene.variant for g in prefix)
    if count > lib.variants[gene.variant].max_count:
        raise DesignError(
            "max-count", f"more than {lib.variants[gene.variant].max_count} modules of variant {gene.variant}", index
        )


def check_complete(genes: Sequence[Gene], library: Library | None = None) -> None:
    """Raise :class:`DesignError` if a design with these (individually valid) genes may not stop here."""
    rules = (library or load_library()).rules
    n = len(genes)
    if not rules.dof_min <= n <= rules.dof_max:
        raise DesignError("dof", f"{n} module{'' if n == 1 else 's'}; DoF must be in {rules.dof_min}..{rules.dof_max}")
    if n > rules.last_variant_above_dof and genes[-1].variant != rules.last_variant:
        raise DesignError(
            "last-variant",
            f"with more than {rules.last_variant_above_dof} DoF the last module must be {rules.last_variant}",
            n,
        )


def all_genes(conventional_only: bool = False, library: Library | None = None) -> list[Gene]:
    """Every gene the library allows in isolation, in a fixed order (the environment's action table)."""
    lib = library or load_library()
    genes = []
    for v in lib.rules.order:
        for u, unit in lib.units.items():
            for a in lib.twist_angles_deg:
                if conventional_only and a != 0:
                    continue
                for link in list(lib.links) if unit.has_link else [None]:
                    genes.append(Gene(v, u, a, link))
    return genes


def all_designs(dof: int, conventional_only: bool = False, library: Library | None = None) -> list[Design]:
    """Every valid composition of ``dof`` modules, in a fixed order (:func:`all_genes`' at each module).

    Args:
        dof: the number of modules.
        conventional_only: only twist 0 (case III's library).
        library: the module library (default: the shipped one).

    Returns:
        The designs; 3,000 conventional 3-DoF ones with the shipped library.
    """
    lib = library or load_library()
    genes = all_genes(conventional_only, lib)
    prefixes: list[tuple[Gene, ...]] = [()]
    for _ in range(dof):  # grown module by module: a broken prefix is dropped once, not per completion
        prefixes = [(*p, g) for p in prefixes for g in genes if can_append(p, g, conventional_only, lib)]
    return [Design(p) for p in prefixes if can_stop(p, lib)]


def can_append(
    prefix: Sequence[Gene], gene: Gene, conventional_only: bool = False, library: Library | None = None
) -> bool:
    """Whether ``gene`` may follow ``prefix`` (:func:`check_gene` without the error)."""
    try:
        check_gene(prefix, gene, conventional_only, library)
    except DesignError:
        return False
    return True


def can_stop(genes: Iterable[Gene], library: Library | None = None) -> bool:
    """Whether a design may end after ``genes`` (:func:`check_complete` without the error)."""
    try:
        check_complete(list(genes), library)
    except DesignError:
        return False
    return True


def random_design(
    rng: np.random.Generator,
    dof: int | None = None,
    conventional_only: bool = False,
    library: Library | None = None,
) -> Design:
    """A uniformly drawn valid composition: DoF, then the H/L split, then each gene's unit, twist, link.

    Only the first and the last variant of the rules' order are drawn: enough for the task generators'
    arms; the random-search designer refuses a library of more variants.
    """
    lib = library or load_library()
    rules = lib.rules
    n = int(rng.integers(rules.dof_min, rules.dof_max + 1)) if dof is None else dof
    first, last = rules.order[0], rules.order[-1]
    max_first, max_last = lib.variants[first].max_count, lib.variants[last].max_count
    # Number of modules of the first variant: at least one, and leave room for the rules on the last.
    lo = max(1, n - max_last)
    hi = min(max_first, n - 1 if n > rules.last_variant_above_dof else n)
    if lo > hi:
        raise DesignError("dof", f"no valid composition has {n} modules")
    n_first = int(rng.integers(lo, hi + 1))
    twists = [0] if conventional_only else list(lib.twist_angles_deg)
    genes = []
    for i in range(n):
        unit = int(rng.choice(list(lib.units)))
        link = str(rng.choice(list(lib.links))) if lib.units[unit].has_link else None
        genes.append(Gene(first if i < n_first else last, unit, int(rng.choice(twists)), link))
    return Design(tuple(genes)).validate(conventional_only, lib)
