"""Number and text formatting shared by the report's tables: numbers, intervals, Markdown and LaTeX escapes."""

from __future__ import annotations

import math


def fmt(x, digits=2) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def fmt_d(d: float) -> str:
    return f"{d:g}" if math.isfinite(d) else "-"


def num(x) -> str:
    return "" if x is None or (isinstance(x, float) and not math.isfinite(x)) else repr(float(x))


def ci_nums(ci) -> list[str]:
    return ["", ""] if ci is None else [repr(float(ci[0])), repr(float(ci[1]))]


def md_escape(s: str) -> str:
    return s.replace("|", "\\|").replace("*", "\\*").replace("_", "\\_")


_TEX = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_", "{": r"\{",
        "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}"}


def tex_escape(s: str) -> str:
    return "".join(_TEX.get(ch, ch) for ch in s)


def md_method(m: str) -> str:
    return md_escape(m.replace("chi*", "χ*"))


def ci_cells(ci) -> list[str]:
    return ["n/a", "n/a"] if ci is None else [repr(float(ci[0])), repr(float(ci[1]))]


def ci_text(ci, digits=2) -> str:
    return "n/a" if ci is None else f"[{fmt(ci[0], digits)}, {fmt(ci[1], digits)}]"
