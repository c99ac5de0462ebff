"""Teaching studies (paper IV-D): a plan as data, questionnaires, simulated
participants, the run, the report, the audit and a DuckDB catalogue.

A study is a folder: ``plan.toml`` and ``sessions/`` with one MCAP session per
participant x phase x trial and one per answered questionnaire. Everything else (a
report, a catalogue) is derived from those files, never the other way round.
"""
