"""A DuckDB catalogue of a study: every event of every session file, queryable with SQL.

Built from the MCAP files (never the other way round: the files stay the source of
truth; a catalogue can be thrown away and rebuilt). Tables:

* ``sessions``: one row per file: file, session_id, participant, grp (the group),
  phase, trial (NULL for questionnaires), instrument (NULL for teaching sessions),
  task, display, n_events.
* ``events``: one row per event: file, session_id, seq, kind, time_ns, and
  ``payload``, the event's kind-specific fields as JSON (DuckDB's JSON functions read
  it: ``payload->>'efficacy'``).
* ``trials`` and ``answers``: the report's rows (``collect.TrialRow``, ``AnswerRow``).
"""

from __future__ import annotations

import json
from pathlib import Path

from ..errors import InvalidInputError
from ..events import payload
from .collect import is_questionnaire, read_folder, rows
from .plan import load_plan


def build_catalogue(study: str | Path, out: str | Path) -> dict[str, int]:
    """Write the catalogue of ``study`` to the new DuckDB file ``out``; row counts per table."""
    import duckdb

    out = Path(out)
    if out.exists():
        raise InvalidInputError(f"{out} exists: a catalogue is written to a new file (delete it to rebuild)")
    plan = load_plan(study)
    files = read_folder(Path(study))
    trials, answers = rows(plan, files)
    sessions, events = [], []
    for sf in files:
        h = sf.state.header
        if sf.name is None or h is None:
            continue
        q = is_questionnaire(sf)
        sessions.append((sf.path.name, sf.state.session_id, h.participant, h.condition, h.phase,
                         None if q else int(sf.name[2]), sf.name[2] if q else None, str(h.task.get("name", "")),
                         h.guidance.display, len(sf.events)))
        for e in sf.events:
            events.append((sf.path.name, e.session_id, e.seq, e.kind, e.time_ns, json.dumps(payload(e))))  # type: ignore[attr-defined]
    tmp = out.with_name(f".{out.name}.partial")
    tmp.unlink(missing_ok=True)
    con = duckdb.connect(str(tmp))
    try:
        con.execute("CREATE TABLE sessions (file VARCHAR, session_id VARCHAR, participant VARCHAR, grp VARCHAR, phase VARCHAR, "
                    "trial INTEGER, instrument VARCHAR, task VARCHAR, display VARCHAR, n_events INTEGER)")
        con.executemany("INSERT INTO sessions VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)", sessions)
        con.execute("CREATE TABLE events (file VARCHAR, session_id VARCHAR, seq BIGINT, kind VARCHAR, time_ns BIGINT, payload JSON)")
        con.executemany("INSERT INTO events VALUES (?, ?, ?, ?, ?, ?)", events)
        con.execute("CREATE TABLE trials (file VARCHAR, participant VARCHAR, grp VARCHAR, phase VARCHAR, trial INTEGER, task VARCHAR, "
                    "n_demos INTEGER, efficacy DOUBLE, efficiency DOUBLE, time_s DOUBLE, demonstrated INTEGER[], simulated BOOLEAN)")
        con.executemany("INSERT INTO trials VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                        [(t.file, t.participant, t.group, t.phase, t.trial, t.task, t.n_demos, t.efficacy, t.efficiency, t.time_s,
                          list(t.demonstrated), t.simulated) for t in trials])
        con.execute("CREATE TABLE answers (file VARCHAR, participant VARCHAR, grp VARCHAR, after_phase VARCHAR, instrument VARCHAR, "
                    "score DOUBLE, weighted_score DOUBLE, answers DOUBLE[], text VARCHAR, simulated BOOLEAN)")
        con.executemany("INSERT INTO answers VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                        [(a.file, a.participant, a.group, a.after_phase, a.instrument, a.score, a.weighted_score, list(a.answers),
                          a.text, a.simulated) for a in answers])
        con.close()
        import os

        os.link(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return {"sessions": len(sessions), "events": len(events), "trials": len(trials), "answers": len(answers)}
