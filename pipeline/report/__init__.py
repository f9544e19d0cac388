"""The model-validation report (results/report.html): one self-contained HTML file.

Figures are base64 PNG data URIs, the CSS is inline, and nothing is fetched from elsewhere,
so the file can be attached to a validation report as it is. Sections: pipeline/report/sections.py.
"""

from __future__ import annotations

import datetime
import html
import importlib.metadata
import logging
from pathlib import Path
from string import Template

from pipeline.io_utils import write_text_atomic
from pipeline.report.artifacts import load_results
from pipeline.report.sections import SECTIONS
from pipeline.report.summary import summary_section
from pipeline.session import Session

log = logging.getLogger(__name__)

_TEMPLATE = Template((Path(__file__).with_name("template.html")).read_text(encoding="utf-8"))


def _css_string(text: str) -> str:
    """text as the inside of a CSS string in the inline style (quotes, backslashes and tags made harmless)."""
    return text.replace("\\", "\\\\").replace('"', '\\"').replace("<", "\\3c ")


def _version() -> str:
    """The pipeline's installed version, for tracing a report to the code that made it."""
    try:
        return importlib.metadata.version("crane-rig-pipeline")
    except importlib.metadata.PackageNotFoundError:
        return "unknown (not installed)"


def write_report(session: Session, results_dir: Path, path: Path) -> None:
    """Write the report for the artifacts in ``results_dir`` to ``path`` (atomically)."""
    res = load_results(Path(results_dir), session)
    toc, body = [], []
    for build in (summary_section, *SECTIONS):
        key, title, content = build(session, res)
        toc.append(f'<li><a href="#{key}">{html.escape(title)}</a></li>')
        body.append(f'<section id="{key}"><h2>{html.escape(title)}</h2>{content}</section>')
    generated = datetime.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    page = _TEMPLATE.substitute(
        title=html.escape(f"Double-pendulum anti-swing rig — {session.name}"),
        generated=generated,
        results=html.escape(str(Path(results_dir).resolve())), version=html.escape(_version()), toc="".join(toc),
        footer=_css_string(f"{session.name}: model-validation report, {generated}"),
        body="\n".join(body))
    write_text_atomic(path, page)
    log.info("report written to %s (%.1f kB)", path, len(page) / 1e3)
