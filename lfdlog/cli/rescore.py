"""``lfdlog rescore``: re-run a session's demonstrations with other settings into a new
file (``lfdlog.rescore``); with the original settings, audit that the derived events repeat.

The determinism audit (no setting changed; ``lfdlog.audit``): decisions (demo sets, K,
per-point success, counts, suggestions, the end) must repeat exactly, numbers (fitted
parameters, BIC, distances, entropy) within the tolerance the original records (else
rel 1e-9, abs 1e-10). Exit status: 0 decisions identical and numbers within tolerance
(or settings changed: no audit); 6 a decision differs (the first is named); 7 decisions
identical but a number beyond the tolerance; 2 bad input.
"""

from __future__ import annotations

import argparse
import sys

from learner.settings import AT_CAP, FAMILIES, SEARCHES
from learner.tpgmm import REPRODUCTIONS

from .options import (
    add_guidance,
    add_key,
    add_settings_file,
    check_family_flags,
    file_layers,
    flag_layers,
    k_range,
    positive_float,
    signer_from_args,
)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("rescore", help="re-run a session's demonstrations with other settings into a new file; "
                       "audit exit: 0 reproduced, 6 a decision differs, 7 a number beyond tolerance",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("src")
    p.add_argument("--out", required=True, help="the new session file (must not exist)")
    add_settings_file(p)  # over the session's settings; the options given over the file
    add_guidance(p)  # unset: as the session recorded them
    # The learner's options a re-scoring may change (left out: as the session recorded them).
    p.add_argument("--learner", dest="family", choices=FAMILIES, default=None,
                   help="re-score with another learner family: tpgmm (the paper's TP-GMM) or promp (a ProMP)")
    p.add_argument("--promp-basis", type=k_range, default=None, help="with a ProMP: the basis counts tried by BIC, 'first,last'")
    p.add_argument("--search", choices=SEARCHES, default=None, help="fit each demo set warm-started or from scratch")
    p.add_argument("--warm-at-cap", choices=AT_CAP, default=None, help="warm fits at the K cap: merge, scratch or stay")
    p.add_argument("--reproduction", choices=REPRODUCTIONS, default=None, help="GMR by time (the paper's), by situation, or by density")
    p.add_argument("--bandwidth-scale", type=positive_float, default=None, help="with the situation reproduction: its bandwidth in grid spacings")
    p.add_argument("--allow-damaged", action="store_true", help="re-score a damaged source as far as it can be read")
    add_key(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from ..errors import InvalidInputError, LfdlogError
    from ..audit import compare
    from ..rescore import rescore
    from ..store.file_format import file_sha256
    from ..store.verdict import DAMAGED
    from .integrity import warn_unless_intact
    from ..output import refuse_existing, refuse_source

    if args.weights is not None and not args.weights.strip():
        raise InvalidInputError("--weights is empty: give alpha,beta,gamma (or leave the option out to audit)")
    # The session's settings, under the settings file's tables, under the options given.
    file_learner, file_guidance = file_layers(args)
    flags_learner, flags_guidance = flag_layers(args)
    learner = {**file_learner, **flags_learner}
    guidance = {**file_guidance, **flags_guidance}
    refuse_source(args.out, args.src)
    refuse_existing(args.out)
    verdict = warn_unless_intact(args.src, "rescore")
    if verdict.status == DAMAGED and not args.allow_damaged:
        raise InvalidInputError(f"{args.src} is damaged: not re-scored (--allow-damaged re-scores what can be read)")
    if flags_learner:  # a learner option: the family it runs with must read it (without --learner, the session's)
        from ..store.reader import SessionReader

        family = learner.get("family") or SessionReader(args.src, warn=False, skip_damaged=args.allow_damaged).header().learner.family
        check_family_flags(flags_learner, [family])
    signer = signer_from_args(args)
    before = file_sha256(args.src)
    with tqdm(desc="re-scoring", unit="event", file=sys.stderr, disable=args.quiet) as bar:
        summary = rescore(args.src, args.out, learner=learner or None, guidance=guidance, progress=bar.update,
                          allow_damaged=args.allow_damaged, signer=signer)
    if file_sha256(args.src) != before:  # the original is only read: this would be a bug
        raise LfdlogError(f"{args.src} changed while it was re-scored: report this as a bug")
    print(f"wrote {args.out}: session {summary.new_session}, re-scored from {summary.source_session} ({summary.n_demos} demos)")
    print(f"{'update':>6} {'efficacy before':>16} {'after':>7} {'suggested before':>17} {'after':>6}")
    for i in range(max(len(summary.efficacy_before), len(summary.efficacy_after))):
        eb = summary.efficacy_before[i] if i < len(summary.efficacy_before) else float("nan")
        ea = summary.efficacy_after[i] if i < len(summary.efficacy_after) else float("nan")
        sb = summary.suggestions_before[i] if i < len(summary.suggestions_before) else None
        sa = summary.suggestions_after[i] if i < len(summary.suggestions_after) else None
        mark = "  *" if sb != sa else ""
        print(f"{i + 1:>6} {eb:16.3f} {ea:7.3f} {str(sb):>17} {str(sa):>6}{mark}")
    changed = summary.changed_suggestions
    print(f"suggestions that differ: {len(changed)} of {len(summary.suggestions_before)}")
    if not (guidance or learner or args.settings):
        report = compare(args.src, args.out)
        lines = report.lines()
        print("determinism audit: " + lines[0])
        for line in lines[1:] + [f"  {p}" for p in report.problems[1:6]]:
            print(line)
        return report.exit_code
    return 0
