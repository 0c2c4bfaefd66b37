"""The ``[fly]`` TOML the README and the docs show users is a valid FlightConfig."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

from pmpc_offboard.service.flight_config import FlightConfig

ROOT = Path(__file__).resolve().parents[2]


def _fly_tables() -> list[tuple[str, dict[str, object]]]:
    found = []
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for block in re.findall(r"```toml\n(.*?)```", path.read_text(), re.S):
            doc = tomllib.loads(block)
            if "fly" in doc:
                found.append((path.name, doc["fly"]))
    return found


def test_every_fly_table_shown_to_users_loads():
    tables = _fly_tables()
    assert tables, "no [fly] example in README.md or docs/"
    for _name, table in tables:
        FlightConfig.from_dict(table)  # a stale or misplaced key is a ConfigError naming it
