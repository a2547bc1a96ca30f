"""How a report names the store it read: REPORT.md, the provenance sidecars and the PNG
metadata are committed and shared, so they must not carry this machine's absolute paths or a
server's password."""

from __future__ import annotations

from pathlib import Path
from urllib.parse import urlsplit, urlunsplit


def shown_uri(uri: str, cwd: Path | None = None, home: Path | None = None) -> str:
    """The store as REPORT.md names it, without this machine's absolute paths (the report is
    committed and shared): a sqlite file relative to the working folder (``sqlite:///mlflow.db``),
    else under ``~``, else ``sqlite:///…/<file>``; a server URI without its user:password@.
    The provenance sidecars record the same."""
    if uri.startswith("sqlite:///"):
        path = Path(uri.removeprefix("sqlite:///"))
        if not path.is_absolute():
            return uri
        for root, prefix in ((cwd or Path.cwd(), ""), (home or Path.home(), "~/")):
            try:
                return "sqlite:///" + prefix + str(path.relative_to(root.resolve()))
            except ValueError:
                continue
        return f"sqlite:///…/{path.name}"
    parts = urlsplit(uri)
    if parts.username or parts.password:
        netloc = parts.hostname + (f":{parts.port}" if parts.port else "")
        return urlunsplit(parts._replace(netloc=netloc))
    return uri
