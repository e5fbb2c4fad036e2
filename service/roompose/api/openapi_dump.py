"""Write the app's OpenAPI document: ``python -m roompose.api.openapi_dump openapi/openapi.json``.

It also writes ``room.schema.json`` beside it and ``docs/room-format.md`` (the room format).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from roompose.core.roomschema import room_format_markdown, room_json_schema


def openapi_document() -> dict[str, Any]:
    from roompose.api.app import create_app
    from roompose.settings import Settings

    doc: dict[str, Any] = create_app(Settings()).openapi()
    return doc


def render() -> str:
    return json.dumps(openapi_document(), indent=2, sort_keys=True) + "\n"


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m roompose.api.openapi_dump OUTPUT.json", file=sys.stderr)
        return 2
    out = Path(args[0])
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(render())
    # The room format beside it, and its page in docs/, from the same validator constants.
    (out.parent / "room.schema.json").write_text(render_room_schema())
    docs = out.parent.parent / "docs"
    if docs.is_dir():
        (docs / "room-format.md").write_text(room_format_markdown())
    return 0


def render_room_schema() -> str:
    return json.dumps(room_json_schema(), indent=2, sort_keys=True, ensure_ascii=False) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
