"""Every page of the dock view, built straight from a store whose every text field is hostile, parses to
only the view's own markup: the allowed elements and attributes, hrefs inside the view, and the stored text
back as text. Hypothesis draws the strings (markup, quotes, entities, control and non-BMP characters, URL
syntax) — the class of cases, not one ``<script>``."""

from __future__ import annotations

import re
from html.parser import HTMLParser
from urllib.parse import unquote, urlsplit

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dock.station.web.html import Links, shown
from dock.station.web.pages import device_page, fleet_page, sessions_page
from dock.station.store import Store
from rehab_link import new_secret

TAGS = {"html", "head", "meta", "link", "title", "style", "body", "nav", "a", "h1", "h2", "p", "table", "thead",
        "tbody", "tr", "th", "td", "span", "code"}
ATTRS = {"lang", "charset", "name", "content", "rel", "href", "http-equiv", "class", "colspan"}
NASTY = ['<script>alert(1)</script>', '"><img src=x onerror=alert(1)>', "'; DROP TABLE devices; --", "&amp;&lt;",
         "javascript:alert(1)", "//evil.example/x", "a/../../b", "%2e%2e%2f", "\u202egnp.exe", "<!--", "]]>",
         "</td></tr></table><form>", "\x00\x01", "😀" * 3, "a:1", "?token=x#frag", "<style>*{}</style>"]


class _Page(HTMLParser):
    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.tags: list[str] = []
        self.attrs: list[tuple[str, str | None]] = []
        self.text: list[str] = []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        self.attrs.extend(attrs)

    def handle_data(self, data):
        self.text.append(data)


def _check(html: str, expected_text: list[str], links: Links) -> None:
    page = _Page()
    page.feed(html)
    page.close()
    assert set(page.tags) <= TAGS, set(page.tags) - TAGS
    assert {a for a, _ in page.attrs} <= ATTRS
    for name, value in page.attrs:
        if name == "href":
            assert value == "data:," or (value.startswith("/") and not value.startswith("//")), value
            assert urlsplit(value).scheme in ("", "data") and not urlsplit(value).netloc, value
    text = "".join(page.text)
    for t in expected_text:
        assert t in text, t


def _visible(s: str) -> str:
    return shown(s)  # control characters as U+FFFD: each would be an HTML parse error


text = st.one_of(st.sampled_from(NASTY), st.text(min_size=1, max_size=40),
                 st.lists(st.sampled_from(NASTY), min_size=2, max_size=3).map("".join))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(device=text, label=text, peer=text, outcome=text)
def test_every_page_escapes_whatever_the_store_holds(tmp_path_factory, device, label, peer, outcome) -> None:
    db = tmp_path_factory.mktemp("esc") / "dock.db"
    with Store(db) as store:
        store.add_device(device, new_secret(), label)
        docking = store.begin_docking(device, peer)
        store.store_telemetry(device, docking, [{"seq": 1, "session": 7, "t_us": 5, "spikes": 1}])
        store.end_docking(docking, outcome)
        for links in (Links(), Links("tok<&>\"'")):
            _check(fleet_page(store, links), [_visible(device), _visible(label), _visible(outcome)], links)
            _check(device_page(store, links, device), [_visible(device), _visible(label), _visible(peer)], links)
            _check(sessions_page(store, links), [_visible(device)], links)
            hrefs = re.findall(r'href="([^"]*)"', device_page(store, links, device))
            # the device's own links lead back to it: its id survives the percent-encoding
            assert any(unquote(h.split("?")[0]) == f"/devices/{device}/progress" for h in hrefs)
