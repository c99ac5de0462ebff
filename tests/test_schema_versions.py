"""A change to an event kind's stored form bumps its schema version.

Each kind's JSON Schema as stored (``codec.stored_schema``, without titles and
descriptions: the words may change, the form may not) has a digest recorded per schema
version in tests/data/event_schema_digests.json. A field added, removed, retyped or given
another default (nested settings included: the header's ``learner``) at the same version
fails here, so an older lfdlog says "newer" of a new file instead of "invalid" (fields
joined SessionStarted v2 and SessionEnded v1 without a bump before this test existed).

The digests are of the locked pydantic's schemas (requirements-lock.txt): a pydantic that
writes its schemas otherwise changes every stored form, which this test then names too.

After a deliberate change: bump the kind's ``SCHEMA_VERSION``, register an upcaster from
the old version (lfdlog/upcasts.py), then record the new digest (old ones are never
changed):

    .venv/bin/python -m tests.test_schema_versions --record
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path
from typing import Any

from pydantic import create_model

from lfdlog.codec import canonical, stored_schema
from lfdlog.events import EVENT_CLASSES, PhaseChanged
from lfdlog.upcasts import UPCASTERS

RECORD = Path(__file__).parent / "data" / "event_schema_digests.json"


def _form(node: Any) -> Any:
    if isinstance(node, dict):
        return {k: _form(v) for k, v in node.items() if k not in ("title", "description")}
    if isinstance(node, list):
        return [_form(v) for v in node]
    return node


def form_digest(cls: type) -> str:
    return hashlib.sha256(canonical(_form(stored_schema(cls)))).hexdigest()


def kind_of(cls: type) -> str:
    return cls.model_fields["kind"].default


def test_every_kind_s_stored_form_is_the_one_recorded_for_its_version() -> None:
    recorded = json.loads(RECORD.read_text())
    changed = []
    for cls in EVENT_CLASSES:
        kind, version = kind_of(cls), str(cls.SCHEMA_VERSION)
        if recorded.get(kind, {}).get(version) != form_digest(cls):
            changed.append(f"{kind} version {version}")
    assert not changed, ("stored form changed without a new schema version: " + ", ".join(changed)
                         + " (bump SCHEMA_VERSION, add an upcaster, then `python -m tests.test_schema_versions --record`)")


def test_every_older_version_has_its_upcaster() -> None:
    for cls in EVENT_CLASSES:
        missing = [v for v in range(1, cls.SCHEMA_VERSION) if (kind_of(cls), v) not in UPCASTERS]
        assert not missing, f"{kind_of(cls)}: no upcaster from version(s) {missing}"


def test_a_field_added_changes_the_digest() -> None:
    more = create_model("PhaseChangedPlus", __base__=PhaseChanged, note=(str, ""))
    assert form_digest(more) != form_digest(PhaseChanged)
    retyped = create_model("PhaseChangedRetyped", __base__=PhaseChanged, reason=(int, 0))
    assert form_digest(retyped) != form_digest(PhaseChanged)


def record() -> None:
    recorded = json.loads(RECORD.read_text()) if RECORD.exists() else {}
    for cls in EVENT_CLASSES:
        kind, version = kind_of(cls), str(cls.SCHEMA_VERSION)
        held = recorded.setdefault(kind, {})
        if version in held and held[version] != form_digest(cls):
            sys.exit(f"{kind} version {version} is recorded with another form: bump its SCHEMA_VERSION (never rewrite a digest)")
        held.setdefault(version, form_digest(cls))
    tmp = RECORD.with_suffix(".tmp")
    tmp.write_text(json.dumps(recorded, indent=1, sort_keys=True) + "\n")
    tmp.replace(RECORD)
    print(f"recorded {RECORD}")


if __name__ == "__main__" and "--record" in sys.argv:
    record()
