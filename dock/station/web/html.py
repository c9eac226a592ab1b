"""HTML for the dock's web view: escaping, the page shell, tables and links.

Everything the store holds came from somewhere else — device ids and labels from whoever registered them,
patient ids, peers and reasons from the wheelchairs — so it is hostile text. Only :class:`Markup` (built
here, from escaped parts) reaches a page unescaped; every other value goes through :func:`esc`
(``html.escape`` with quotes, so it is safe in text and in attributes). Links carry their target through
:meth:`Links.href`, which percent-encodes each path segment before it is escaped for the attribute.

The pages reference nothing outside themselves (styles inline, no script, no image but ``data:`` URIs, an
empty ``data:`` favicon) and render the same with JavaScript off; the server's Content-Security-Policy
(:data:`CSP`) forbids anything else, so a slip here shows as a browser error in the tests, not as a leak.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from html import escape
from urllib.parse import quote, urlencode

#: the header every page is served with: no script, no external resource, no framing, no form target
CSP = ("default-src 'none'; style-src 'unsafe-inline'; img-src data:; base-uri 'none'; form-action 'none'; "
       "frame-ancestors 'none'")

STYLE = """
body { font-family: system-ui, sans-serif; max-width: 1200px; margin: 1.5em auto; padding: 0 1em; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 1.2em; font-size: 0.85em; }
th, td { border: 1px solid #bbb; padding: 0.2em 0.5em; text-align: left; vertical-align: top; }
th { background: #eee; }
.caption, .note { font-size: 0.85em; color: #555; }
.ok { color: #070; } .bad { color: #b00; font-weight: bold; } .wait { color: #a60; }
code { font-size: 0.95em; }
"""


NAV_STYLE = "nav { border-bottom: 1px solid #ccc; padding-bottom: 0.5em; margin-bottom: 1em; }\n" \
            "nav a { margin-right: 1.2em; font-weight: bold; }"


class Markup(str):
    """Text that is already HTML (built by this module from escaped parts): never escaped again."""


#: C0 controls and DEL (but tab, newline, carriage return): an HTML parse error each, shown as U+FFFD
_CONTROL = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f\x7f]")


def shown(text: str) -> str:
    """``text`` as a page shows it: control characters replaced by U+FFFD (the replacement character)."""
    return _CONTROL.sub("\ufffd", text)


def esc(value: object) -> Markup:
    """``value`` as HTML text: :class:`Markup` as it is, ``None`` as ``-``, anything else escaped (and
    :func:`shown`)."""
    if isinstance(value, Markup):
        return value
    return Markup(escape(shown("-" if value is None else str(value)), quote=True))


def join(parts: Iterable[object], sep: str = "") -> Markup:
    return Markup(esc(sep).join(esc(p) for p in parts))


@dataclass(frozen=True)
class Links:
    """Builds hrefs inside the view. ``token``: the access token the request came with as ``?token=``, carried
    on every link so that following one stays authorised (a token sent as a header is not put into pages)."""

    token: str | None = None

    def href(self, *segments: object) -> str:
        # each segment percent-encoded ("/" too); ":" kept, as in session ids (absolute paths: never a scheme)
        path = "/" + "/".join(quote(str(s), safe=":") for s in segments)  # href("") is the fleet page, "/"
        return path + (("?" + urlencode({"token": self.token})) if self.token else "")

    def a(self, text: object, *segments: object) -> Markup:
        return Markup(f'<a href="{esc(self.href(*segments))}">{esc(text)}</a>')


def table(header: Sequence[str], rows: Iterable[Sequence[object]], caption: str = "") -> Markup:
    """A table; cells are escaped unless they are :class:`Markup` (a link, a coloured state)."""
    out = ["<table><thead><tr>", *(f"<th>{esc(h)}</th>" for h in header), "</tr></thead><tbody>"]
    n = 0
    for row in rows:
        out.append("<tr>" + "".join(f"<td>{esc(c)}</td>" for c in row) + "</tr>")
        n += 1
    if n == 0:
        out.append(f'<tr><td colspan="{len(header)}">none</td></tr>')
    out.append("</tbody></table>")
    if caption:
        out.append(f'<p class="caption">{esc(caption)}</p>')
    return Markup("".join(out))


def para(*parts: object, cls: str = "") -> Markup:
    attr = f' class="{esc(cls)}"' if cls else ""
    return Markup(f"<p{attr}>{join(parts)}</p>")


def heading(level: int, *parts: object) -> Markup:
    return Markup(f"<h{level}>{join(parts)}</h{level}>")


def span(cls: str, text: object) -> Markup:
    return Markup(f'<span class="{esc(cls)}">{esc(text)}</span>')


def nav(links: Links) -> Markup:
    """The bar at the top of every page."""
    return Markup("<nav>" + links.a("Fleet", "") + links.a("Sessions", "sessions") + links.a("Patients", "patients")
                  + "</nav>")


def page(title: str, body: Iterable[object], links: Links, *, refresh_s: int | None = None) -> str:
    """A whole page. ``refresh_s``: the browser reloads it that often (a ``<meta>`` refresh: no script needed)."""
    head = ['<!DOCTYPE html>', '<html lang="en"><head><meta charset="utf-8">',
            '<meta name="viewport" content="width=device-width, initial-scale=1">',
            '<meta name="referrer" content="no-referrer">', '<link rel="icon" href="data:,">']
    if refresh_s is not None:
        head.append(f'<meta http-equiv="refresh" content="{int(refresh_s)}">')
    head.append(f"<title>{esc(title)} — NeuRehab dock</title><style>{STYLE}{NAV_STYLE}</style></head><body>")
    return "\n".join([*head, nav(links), heading(1, title), *(esc(b) for b in body), "</body></html>"]) + "\n"


def with_nav(document_html: str, links: Links) -> str:
    """A page written by the report's :func:`dock.report.html.to_html` with the view's bar on top and its style
    (the first ``<body>`` and ``</head>`` are the tags: the report escapes every text it writes)."""
    out = document_html.replace("</head>", f"<style>{NAV_STYLE}</style></head>", 1)
    return out.replace("<body>", "<body>" + nav(links), 1)
