"""Option groups shared by the commands, declared once, and ``settings_from_args``.

``add_task``, ``add_learner`` (``--settings FILE``, ``--k-range``, ``--reg``...),
``add_guidance`` (``--rule``, ``--weights``, ``--formula``, optionally ``--display``),
``add_max_demos``, ``add_seed`` and ``add_cache`` add the options; ``settings_from_args``
turns them into the learner's settings (its defaults, under the settings file, under the
options given), refusing bad values as ``InvalidInputError`` naming the key. Closed sets of values are
``choices``: rules from ``learner.guidance.RULES``, formulas from
``learner.entropy.FORMULAS``, demo sources from ``learner.demos.SOURCES``, displays.
``LFDLOG_CACHE`` is read here (``cache_from_args``), nowhere else; so are the host
key's ``--key`` / ``$LFDLOG_KEY`` / ``~/.config/lfdlog/host.key`` (``signer_from_args``).
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from learner.demos import EXPERT_STYLES, MAX_SEED, SOURCES, TIMINGS, LibrarySettings
from learner.entropy import FORMULAS, NORMALISATIONS, EntropyWeights
from learner.guidance import HEURISTIC_READINGS, RULES
from learner.assessment import RULE_VARIANTS
from learner.settings import DISPLAYS, FAMILIES, PROXIES, SEARCHES, GuidanceSettings, LearnerSettings
from learner.tpgmm import REPRODUCTIONS
from learner.task import TaskSpec
from learner.tasks import TASKS

from ..demo_cache import DemoCache, default_folder
from ..errors import InvalidInputError
from ..store.file_format import SESSION_ID

if TYPE_CHECKING:
    from ..signing import HostKey
from ..task_files import task_by_name

KEY_ENV = "LFDLOG_KEY"
DEFAULT_KEY = Path("~/.config/lfdlog/host.key")

_DEFAULT_GUIDANCE = GuidanceSettings()
_DEFAULT_LEARNER = LearnerSettings()


# ---------------------------------------------------------------------- value types


def _whole_number(text: str, minimum: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < minimum:
        raise argparse.ArgumentTypeError(f"must be at least {minimum}, got {value}")
    return value


def positive_int(text: str) -> int:
    return _whole_number(text, 1)


def non_negative_int(text: str) -> int:
    return _whole_number(text, 0)


def _finite_float(text: str, allow_zero: bool) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (0 <= value if allow_zero else 0 < value) or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number {'>= 0' if allow_zero else '> 0'}, got {text}")
    return value


def positive_float(text: str) -> float:
    return _finite_float(text, allow_zero=False)


def non_negative_float(text: str) -> float:
    return _finite_float(text, allow_zero=True)


def k_range(text: str) -> tuple[int, int]:
    try:
        lo, hi = (int(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 'first,last' (e.g. 1,8), got {text!r}") from None
    if not 1 <= lo <= hi:
        raise argparse.ArgumentTypeError(f"expected 1 <= first <= last, got {text!r}")
    return lo, hi


def one_of(allowed: tuple[str, ...], what: str):
    """A comma-separated list of values from ``allowed`` (refused naming ``what``)."""

    def parse(text: str) -> list[str]:
        values = [v for v in text.split(",") if v]
        for v in values:
            if v not in allowed:
                raise argparse.ArgumentTypeError(f"unknown {what} {v!r}: choose from {', '.join(allowed)}")
        if not values:
            raise argparse.ArgumentTypeError(f"name at least one {what}: {', '.join(allowed)}")
        return list(dict.fromkeys(values))

    return parse


rules_list = one_of(RULES, "guidance rule")
rule_labels_list = one_of(RULES + tuple(RULE_VARIANTS), "guidance rule")  # a rule or a rule with a reading


def seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"a seed is a whole number 0..{MAX_SEED}, got {value}")
    return value


def seeds_list(text: str) -> list[int]:
    values = [seed(v) for v in text.split(",") if v]
    if not values or len(set(values)) != len(values):
        raise argparse.ArgumentTypeError(f"expected distinct comma-separated seeds, got {text!r}")
    return values
sources_list = one_of(SOURCES, "demo source")


def session_id(text: str) -> str:
    """A session id: 1 to 64 of ``[A-Za-z0-9_-]`` (it names a file under ``sessions/``)."""
    if not SESSION_ID.fullmatch(text):
        raise argparse.ArgumentTypeError(f"a session id is 1 to 64 letters, digits, '_' or '-', got {text!r}")
    return text


# ---------------------------------------------------------------------- option groups


def add_task(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", default="maze", help=f"built-in task ({', '.join(TASKS)}) or a .json/.toml task file")


def add_settings_file(p: argparse.ArgumentParser) -> None:
    p.add_argument("--settings", default=None, metavar="FILE",
                   help="learner and guidance settings from a TOML file of [learner] and [guidance] tables, keyed as the session "
                        "header's fields ('lfdlog info SESSION --settings' prints a session's); the options given here override it")


def add_learner(p: argparse.ArgumentParser, *, many_families: bool = False) -> None:
    """The learner's most used options (every field: ``--settings FILE``); they default to
    None: unset, the settings file's value or the learner's default holds. With
    ``many_families`` (the experiment), ``--learner`` takes a comma-separated list
    (``args.families``), run one after the other."""
    d = _DEFAULT_LEARNER
    add_settings_file(p)
    if many_families:
        p.add_argument("--learner", dest="families", type=one_of(FAMILIES, "learner"), default=None,
                       help=f"comma-separated learner families run one after the other: {', '.join(FAMILIES)} (default {d.family})")
    else:
        p.add_argument("--learner", dest="family", choices=FAMILIES, default=None,
                       help=f"the learner family: tpgmm (the paper's TP-GMM + GMR) or promp (a ProMP conditioned on the "
                            f"start and goal; docs/promp.md) (default {d.family})")
    p.add_argument("--promp-basis", type=k_range, default=None,
                   help=f"with --learner promp: the basis functions per dimension tried by BIC, 'first,last' "
                        f"(default {d.promp_basis[0]},{d.promp_basis[1]})")
    p.add_argument("--k-range", type=k_range, default=None, help="K tried by BIC, 'first,last' (default 1,8)")
    p.add_argument("--k-grow", type=non_negative_int, default=None,
                   help=f"while BIC picks the top K, try this many more (up to {d.k_cap}); 0 keeps the range (default {d.k_grow})")
    p.add_argument("--reg", type=positive_float, default=None, help="TP-GMM covariance regularisation in m^2 (default 1e-6)")
    p.add_argument("--search", choices=SEARCHES, default=None,
                   help=f"each fit after the first warm-started from the previous one, or from scratch (default {d.search})")
    p.add_argument("--reproduction", choices=REPRODUCTIONS, default=None,
                   help=f"how GMR weighs the components: by time (the paper's), also by the start situation, or by the product's density "
                        f"(default {d.reproduction}; docs/learner.md 'Efficacy drops')")
    p.add_argument("--bandwidth-scale", type=positive_float, default=None,
                   help=f"with --reproduction situation: the kernel's bandwidth in the task's grid spacings (default {d.bandwidth_scale:g}, "
                        "fixed beforehand; 4 did best on the maze but was chosen after seeing the outcomes: docs/learner.md 'Efficacy drops')")


def add_guidance(p: argparse.ArgumentParser, *, rule: bool = True, display: bool = False) -> None:
    """``--rule`` (if ``rule``), ``--weights``, ``--formula``, ``--normalisation``,
    ``--heuristic``, ``--proxy`` and ``--display`` (if ``display``). They default to None:
    unset, the settings file's value holds, else the learner's default (re-scoring: the
    session's); the help says the learner's default."""
    d = _DEFAULT_GUIDANCE
    if rule:
        p.add_argument("--rule", default=None, choices=RULES, help=f"guidance rule (default {d.rule})")
    p.add_argument("--weights", default=None, help="entropy weights alpha,beta,gamma (default 1,1,1)")
    p.add_argument("--formula", default=None, choices=FORMULAS, help=f"entropy formula (default {d.formula})")
    p.add_argument("--normalisation", default=None, choices=NORMALISATIONS,
                   help=f"entropy feature scales: fixed task scales or the paper's grid maximum (default {d.normalisation})")
    p.add_argument("--heuristic", default=None, choices=HEURISTIC_READINGS,
                   help=f"the heuristic rule's reading of 'within 4 cm' / 'surrounded' (default {d.heuristic})")
    p.add_argument("--proxy", default=None, choices=PROXIES,
                   help=f"the lookahead rule's proxy teacher (default {d.proxy}; 'planner' on planner demos is an oracle)")
    if display:
        p.add_argument("--display", default=None, choices=DISPLAYS, help=f"what the teacher is shown (default {d.display})")


class _DeprecatedAlias(argparse.Action):
    """An old option name that still works and says which one replaces it."""

    def __init__(self, *args, new: str = "", **kwargs) -> None:
        self.new = new
        super().__init__(*args, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        print(f"note: {option_string} is deprecated, use {self.new} (the same in every command)", file=sys.stderr)
        setattr(namespace, self.dest, values)


def add_max_demos(p: argparse.ArgumentParser, default: int = 20, deprecated_alias: str | None = None) -> None:
    """``--max-demos``: the one name of the demo budget (``deprecated_alias`` still accepted, with a note)."""
    p.add_argument("--max-demos", type=positive_int, default=default, help=f"stop after this many demos (default {default})")
    if deprecated_alias:
        p.add_argument(deprecated_alias, dest="max_demos", type=positive_int, action=_DeprecatedAlias, new="--max-demos",
                       help="deprecated: --max-demos")


def add_demo_source(p: argparse.ArgumentParser) -> None:
    """How the simulated demos are made: planner timing, expert style."""
    p.add_argument("--timing", default="trapezoid", choices=TIMINGS, help="planner demos' timing profile (default trapezoid)")
    p.add_argument("--expert-style", default="human", choices=sorted(EXPERT_STYLES), help="the simulated expert (default human)")


def library_settings(args: argparse.Namespace, source: str, seed: int) -> LibrarySettings:
    """The demo-library settings of ``source`` at ``seed`` from ``add_demo_source``'s options."""
    return LibrarySettings(
        source=source, seed=seed, timing=getattr(args, "timing", "trapezoid"),  # type: ignore[arg-type]
        expert=EXPERT_STYLES[getattr(args, "expert_style", "human")],
    )


def add_source(p: argparse.ArgumentParser) -> None:
    p.add_argument("--source", default="expert", choices=SOURCES, help="demo source (default expert)")


def add_seed(p: argparse.ArgumentParser, help: str = "random seed of the demo libraries and the random rule (default 0)") -> None:
    p.add_argument("--seed", type=seed, default=0, help=help)


def add_cache(p: argparse.ArgumentParser) -> None:
    p.add_argument("--cache", default=None, help="demo library cache folder (default $LFDLOG_CACHE or ~/.cache/lfdlog)")


class _OneKey(argparse.Action):
    """``--key`` given once: a session is signed by one host key, so a second ``--key``
    is refused rather than silently replacing the first."""

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        if getattr(namespace, self.dest, None) is not None:
            parser.error(f"--key given twice ({getattr(namespace, self.dest)}, {values}): a session is signed by one host key; give one")
        setattr(namespace, self.dest, values)


def add_key(p: argparse.ArgumentParser) -> None:
    """``--key`` and ``--unsigned``: the host key that signs the session."""
    p.add_argument("--key", default=None, action=_OneKey,
                   help=f"host key that signs the session (default ${KEY_ENV}, else {DEFAULT_KEY} if it exists; make one with 'lfdlog key new')")
    p.add_argument("--unsigned", action="store_true", help="record without signing, even if a host key is found")


def key_path_from_args(args: argparse.Namespace) -> Path | None:
    """The host key file: ``--key``, else ``$LFDLOG_KEY``, else ``~/.config/lfdlog/host.key``
    if it exists, else None (``--unsigned``: None)."""
    if getattr(args, "key", None) == "":
        raise InvalidInputError("--key is empty (an unset variable?): give the host key file, or --unsigned to record without one")
    if getattr(args, "unsigned", False):
        if getattr(args, "key", None):
            raise InvalidInputError("--key and --unsigned contradict each other: give one")
        return None
    if getattr(args, "key", None):
        return Path(args.key)
    if os.environ.get(KEY_ENV):
        return Path(os.environ[KEY_ENV])
    default = DEFAULT_KEY.expanduser()
    return default if default.exists() else None


def signer_from_args(args: argparse.Namespace) -> HostKey | None:
    """The loaded host key (see ``key_path_from_args``), or None: the session is unsigned
    (said on stderr unless ``--unsigned`` asked for it)."""
    path = key_path_from_args(args)
    if path is None:
        if not getattr(args, "unsigned", False):
            print(f"note: no host key ({KEY_ENV} unset, no {DEFAULT_KEY}): the session is recorded unsigned "
                  "(make a key with 'lfdlog key new PATH')", file=sys.stderr)
        return None
    from ..signing import load_key_file

    return load_key_file(path)


def add_simulated_teacher(p: argparse.ArgumentParser, *, display: bool = False) -> None:
    """What ``teach`` and ``simulate`` share: task, guidance, the teacher's demo source,
    first point and demo budget, learner settings, seed and cache."""
    add_task(p)
    add_guidance(p, display=display)
    add_source(p)
    add_demo_source(p)
    p.add_argument("--start", type=int, default=0, help="grid index of the first demo (default 0)")
    add_max_demos(p)
    add_learner(p)
    add_seed(p)
    add_cache(p)


# ---------------------------------------------------------------------- settings


@dataclass(frozen=True)
class Settings:
    task: TaskSpec
    learner: LearnerSettings
    guidance: GuidanceSettings


# Options whose value is a comma list of numbers, which may start with '-': argparse
# (before Python 3.13) takes '-1,1,1' for an option, as its negative-number rule covers
# only a single number; '--weights=-1,1,1' always works, and ``join_dash_values`` makes
# '--weights -1,1,1' that form before parsing, so the value reaches the weights' own check.
DASH_VALUE_OPTIONS = frozenset({"--weights"})
_NUMBER_START = re.compile(r"-(\d|\.\d|inf|nan)", re.IGNORECASE)


def join_dash_values(argv: Sequence[str]) -> list[str]:
    """``argv`` with each ``--weights VALUE`` whose VALUE starts like a negative number
    joined into ``--weights=VALUE`` (nothing after a bare ``--`` is touched)."""
    out: list[str] = []
    args = list(argv)
    i = 0
    while i < len(args):
        a = args[i]
        if a == "--":
            out += args[i:]
            break
        if a in DASH_VALUE_OPTIONS and i + 1 < len(args) and _NUMBER_START.match(args[i + 1]):
            out.append(f"{a}={args[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def weights_from(text: str) -> EntropyWeights:
    try:
        return EntropyWeights.parse(text)
    except ValueError as exc:
        raise InvalidInputError(f"--weights: {exc}") from None


def describe_learner(lrn) -> str:
    """The learner's settings in words (a ``LearnerSettings`` or the header's ``LearnerConfig``)."""
    grow = f" growing by {lrn.k_grow} to {lrn.k_cap}" if lrn.k_grow else ""
    search = (f"warm-started (new components {','.join(map(str, lrn.warm_new))}, probe {lrn.warm_probe}, "
              f"at most {lrn.warm_max_iter} steps, at the cap {lrn.warm_at_cap})") if lrn.search == "warm" else (
              "from scratch" if lrn.search == "scratch" else f"by the search {lrn.search!r}, unknown to this version")
    how = {"time": "GMR by time (the paper's)", "density": "GMR weighted by the product's density (not the paper's)"}.get(
        lrn.reproduction, f"GMR weighted by the start situation, bandwidth {lrn.bandwidth_scale:g} grid spacings (not the paper's)"
        if lrn.reproduction == "situation" else f"the reproduction {lrn.reproduction!r}, unknown to this version")
    if getattr(lrn, "family", "tpgmm") == "promp":
        lo, hi = lrn.promp_basis
        return (f"ProMP, {lo}..{hi} basis functions per dimension by BIC, conditioned on the start and goal; weight prior "
                f"{lrn.promp_prior_scale:g} grid spacings, worth {lrn.promp_prior_weight:g} demos; reg {lrn.reg:g} m^2")
    return f"K {lrn.k_range[0]}..{lrn.k_range[1]}{grow}, fits {search}, reg {lrn.reg:g} m^2, init {lrn.init}, {lrn.method}, {how}"


def _given(args: argparse.Namespace, *names: str) -> dict:
    """The options among ``names`` that the command has and were given (not None)."""
    return {n: getattr(args, n) for n in names if getattr(args, n, None) is not None}


LEARNER_FLAGS = ("family", "promp_basis", "k_range", "k_grow", "reg", "search", "warm_at_cap", "reproduction", "bandwidth_scale")
GUIDANCE_FLAGS = ("formula", "rule", "display", "normalisation", "heuristic", "proxy")


def flag_layers(args: argparse.Namespace) -> tuple[dict, dict]:
    """The learner and guidance fields the command line gave (unset options left out)."""
    guidance = _given(args, *GUIDANCE_FLAGS)
    if getattr(args, "weights", None) is not None:
        guidance["weights"] = weights_from(args.weights)
    return _given(args, *LEARNER_FLAGS), guidance


def file_layers(args: argparse.Namespace) -> tuple[dict, dict]:
    """The ``[learner]`` and ``[guidance]`` tables of ``--settings FILE`` (empty without)."""
    if getattr(args, "settings", None) is None:
        return {}, {}
    from ..settings_file import read_settings_file

    tables = read_settings_file(args.settings)
    return tables["learner"], tables["guidance"]


def settings_from_args(args: argparse.Namespace) -> Settings:
    """Task, learner and guidance settings: the learner's defaults, under ``--settings
    FILE``'s tables, under the options given; refused values are ``InvalidInputError``
    naming the key."""
    from ..settings_file import settings_with

    task = task_by_name(args.task)
    file_learner, file_guidance = file_layers(args)
    flags_learner, flags_guidance = flag_layers(args)
    where = f"--settings {args.settings} or the options" if getattr(args, "settings", None) else "the options"
    learner = settings_with(_DEFAULT_LEARNER, file_learner, flags_learner, where=f"{where} [learner]")
    guidance = settings_with(_DEFAULT_GUIDANCE, file_guidance, flags_guidance, where=f"{where} [guidance]")
    if "bandwidth_scale" in flags_learner and learner.reproduction != "situation":
        raise InvalidInputError("--bandwidth-scale applies to --reproduction situation only (the other reproductions have no kernel)")
    check_family_flags(flags_learner, getattr(args, "families", None) or [learner.family])
    return Settings(task, learner, guidance)


TPGMM_FLAGS = ("k_range", "k_grow", "search", "warm_at_cap", "reproduction", "bandwidth_scale")
PROMP_FLAGS = ("promp_basis",)


def check_family_flags(flags: dict, families: Sequence[str]) -> None:
    """``InvalidInputError`` for a learner option given on the command line that none of
    ``families`` reads (it would be recorded and have no effect)."""
    for family, names in (("tpgmm", TPGMM_FLAGS), ("promp", PROMP_FLAGS)):
        given = [n for n in names if n in flags]
        if given and family not in families:
            options = ", ".join("--" + n.replace("_", "-") for n in given)
            raise InvalidInputError(f"{options}: an option of the {family} learner, and this runs {' and '.join(families)} "
                                    f"(--learner {family} to use it)")


def cache_from_args(args: argparse.Namespace) -> DemoCache:
    """The demo-library cache: ``--cache``, else ``$LFDLOG_CACHE``, else ``~/.cache/lfdlog``."""
    return DemoCache(args.cache or default_folder())


def grid_index(task: TaskSpec, index: int, option: str) -> int:
    if not 0 <= index < task.n_points:
        raise InvalidInputError(f"{option} must be a grid index 0..{task.n_points - 1}, got {index}")
    return index


def new_session_path(out: str | None, session_id: str) -> Path:
    """Where a new session is recorded: ``--out``, else ``sessions/<session_id>.mcap`` (the
    default folder is made; a folder the user names must exist). Refused when it exists,
    so the check comes before anything is built or started."""
    from ..output import refuse_existing

    if out:
        path = Path(out)
    else:
        path = Path("sessions") / f"{session_id}.mcap"
        path.parent.mkdir(exist_ok=True)
    refuse_existing(path)
    return path
