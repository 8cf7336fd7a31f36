"""Reading the text files a user gives (JSON, CSV): UTF-8 with or without a byte-order mark, which
Excel's "CSV UTF-8" and Notepad write; errors name the file and its line."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

USER_TEXT_ENCODING = "utf-8-sig"  # UTF-8, a leading byte-order mark skipped


def read_json(path: str | Path, what: str) -> Any:
    """The content of a JSON file (`what` names it where it is missing); ValueError naming its line
    where it does not parse."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} not found: {path}")
    try:
        return json.loads(path.read_text(encoding=USER_TEXT_ENCODING))
    except UnicodeDecodeError as err:
        raise ValueError(f"{path}: not a UTF-8 text file ({err}); save it as UTF-8") from None
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}:{err.lineno}: not valid JSON ({err.msg}, column {err.colno})") from None
