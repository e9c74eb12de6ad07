"""evrr_topics: print the topic contract (names, types, QoS, meaning)."""

from __future__ import annotations

import argparse
import json

from .topics import ALL_TOPICS


def _qos_text(profile) -> str:
    return (
        f"{profile.reliability.name.lower()}, {profile.durability.name.lower()}, "
        f"keep_last {profile.depth}"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Print the EVRR-K topic contract.")
    parser.add_argument("--json", action="store_true", help="machine-readable output")
    args = parser.parse_args(argv)
    rows = [
        {"topic": t.name, "type": t.type_name, "qos": _qos_text(t.qos),
         "publisher": t.publisher, "meaning": t.description}
        for t in ALL_TOPICS
    ]
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    for r in rows:
        print(f"{r['topic']:<24} {r['type']:<34} {r['qos']:<40} {r['publisher']}")
        print(f"{'':<24} {r['meaning']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
