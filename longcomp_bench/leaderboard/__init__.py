"""longcomp_bench.leaderboard: entries (one JSON per method and setting), validation and rendering.

* ``make_entry`` / ``entry_from_runs``: an entry from ``evaluate()`` results (one or several seeds),
  ``write_entry`` / ``read_entry``: ``<leaderboard>/<dataset>/v<version>/<setting>/<method>.json``;
* ``ENTRY_SCHEMA`` (a JSON Schema) and ``check_entry_schema``;
* ``validate_leaderboard``: every entry against the schema, itself and its registered split;
* ``render_leaderboard``: ``README.md`` in the paper's Table I layout and a static ``index.html``.

See ``docs/leaderboard.md``.
"""

from __future__ import annotations

from longcomp_bench.leaderboard.entry import (
    entry_from_runs,
    entry_json,
    entry_path,
    load_result,
    make_entry,
    read_entries,
    read_entry,
    write_entry,
)
from longcomp_bench.leaderboard.render import (
    DEFAULT_REFERENCE,
    RenderOutput,
    build_boards,
    render_leaderboard,
)
from longcomp_bench.leaderboard.schema import (
    ENTRY_FORMAT,
    ENTRY_SCHEMA,
    EntryError,
    check_entry_schema,
    entry_schema_errors,
)
from longcomp_bench.leaderboard.validate import (
    LeaderboardReport,
    Problem,
    consistency_errors,
    manifest_errors,
    validate_entry,
    validate_leaderboard,
)

__all__ = [
    "DEFAULT_REFERENCE",
    "ENTRY_FORMAT",
    "ENTRY_SCHEMA",
    "EntryError",
    "LeaderboardReport",
    "Problem",
    "RenderOutput",
    "build_boards",
    "check_entry_schema",
    "consistency_errors",
    "entry_from_runs",
    "entry_json",
    "entry_path",
    "entry_schema_errors",
    "load_result",
    "make_entry",
    "manifest_errors",
    "read_entries",
    "read_entry",
    "render_leaderboard",
    "validate_entry",
    "validate_leaderboard",
    "write_entry",
]
