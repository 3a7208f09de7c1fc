"""The pages' templates (``cogsym/view/templates/``): HTML with ``{{key}}`` slots, and their scripts."""

from __future__ import annotations

import re
from importlib import resources


def template(name: str) -> str:
    """The text of ``templates/<name>``."""
    return (resources.files("cogsym.view") / "templates" / name).read_text(encoding="utf-8")


def fill_template(name: str, values: dict[str, str]) -> str:
    """The page ``templates/<name>`` with each ``{{key}}`` replaced by ``values[key]``, in one pass (no
    value is searched for slots)."""
    return re.sub(r"\{\{(\w+)\}\}", lambda m: values[m[1]], template(name))


def script_json(data) -> str:
    """``data`` as JSON that may stand inside a ``<script>`` element (``</`` written ``<\\/``)."""
    import json

    return json.dumps(data, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")


def ascii_page(page: str) -> str:
    """``page`` in ASCII, any other character as an HTML character reference (the templates and the JSON
    are ASCII already, so only text such as a title changes), whatever encoding the file is written in."""
    return page.encode("ascii", "xmlcharrefreplace").decode("ascii")
