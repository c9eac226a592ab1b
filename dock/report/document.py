"""The report as data: sections of paragraphs, tables and figures, written out by :mod:`dock.report.markdown`
and :mod:`dock.report.html`.

A section builder (timing, spike budget, behaviour) returns a :class:`Section`; nothing in it knows the output
format. A figure is a file already written into the report folder (PNG, or an animated GIF); the Markdown
links it, the HTML embeds its bytes. :class:`Absent` is a paragraph that says what an input lacks, so a gap in
the measurements reads as a gap, never as a made-up figure.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path


@dataclass(frozen=True)
class Paragraph:
    """Plain text (no markup)."""

    text: str


@dataclass(frozen=True)
class Absent:
    """What the inputs do not hold, and why that part of the report is empty."""

    text: str


@dataclass(frozen=True)
class Table:
    """A table of already formatted cells; ``caption`` says what it measures against what."""

    header: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    caption: str = ""


@dataclass(frozen=True)
class Figure:
    """An image file in the report folder (``path``), its title and a caption naming its reference lines."""

    path: Path
    title: str
    caption: str = ""


Block = Paragraph | Absent | Table | Figure


@dataclass
class Section:
    """A titled list of blocks, and sub-sections one level down."""

    title: str
    blocks: list[Block] = field(default_factory=list)
    subsections: list[Section] = field(default_factory=list)

    def add(self, block: Block) -> None:
        self.blocks.append(block)

    def sub(self, title: str) -> Section:
        s = Section(title)
        self.subsections.append(s)
        return s

    def figures(self) -> list[Figure]:
        """Every figure in this section and its sub-sections, in document order."""
        out = [b for b in self.blocks if isinstance(b, Figure)]
        for s in self.subsections:
            out.extend(s.figures())
        return out

    def absences(self) -> list[str]:
        out = [b.text for b in self.blocks if isinstance(b, Absent)]
        for s in self.subsections:
            out.extend(s.absences())
        return out


@dataclass
class Document:
    """The whole report: a title, an introduction (the inputs) and the sections."""

    title: str
    intro: list[Block] = field(default_factory=list)
    sections: list[Section] = field(default_factory=list)

    def figures(self) -> list[Figure]:
        out = [b for b in self.intro if isinstance(b, Figure)]
        for s in self.sections:
            out.extend(s.figures())
        return out


#: From this magnitude up a fixed-point ``spec`` (``.1f``) prints as ``.4g``: a double holds ~16 significant digits,
#: so the fixed form's further digits are noise (a hostile chair's 1e300 N read as 300 digits).
FIXED_BELOW = 1e15


def fmt(x: float | None, spec: str = ".4g") -> str:
    """A number for a table cell; ``-`` when there is none (a fixed-point ``spec`` beyond :data:`FIXED_BELOW`
    gives ``.4g``)."""
    if x is None:
        return "-"
    if isinstance(x, int) and not isinstance(x, bool):
        return str(x)  # counts and µs stay exact (".4g" would print 10000 as 1e+04)
    if spec.endswith("f") and abs(x) >= FIXED_BELOW:
        return format(x, ".4g")
    return format(x, spec)
