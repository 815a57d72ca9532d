"""
Identified inertials back into a URDF: the document as it was, but for its ``<inertial>``s.

:func:`with_inertials` takes the URDF text a chain was read from
(:func:`.urdf.urdf_chain`) and one body's 10 inertial parameters per chain
joint (:mod:`.inertial`, in the chain link's frame, links merged).  Each
body's chain link (the child link of its moving joint) gets the body's
``<inertial>`` (its centre of mass as the ``<origin>``, the inertia about it
in the link's axes); the links that :mod:`.urdf` merged into the body (its
fixed children: a hand, a flange, a sensor) lose theirs, so that the
written URDF counts nothing twice and reads back as the same bodies.  The
fixed base, links left out of the chain and everything else in the
document (other elements, attributes, comments, spacing) stay as they were:
only the text of the ``<inertial>`` elements changes.
"""

from __future__ import annotations

import re
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike

from ..errors import UrdfError
from .inertial import as_parameters, link_of, PER_BODY

_HIDDEN = re.compile(r'<!--.*?-->|<!\[CDATA\[.*?\]\]>|<\?.*?\?>', re.DOTALL)
_LINK = re.compile(r'<link\b[^>]*?(/?)>', re.DOTALL)
_NAME = re.compile(r'\bname\s*=\s*(["\'])(.*?)\1', re.DOTALL)
_CLOSE = re.compile(r'</link\s*>')
_INERTIAL = re.compile(r'<inertial\b[^>]*?/>|<inertial\b.*?</inertial\s*>', re.DOTALL)


def _masked(text: str) -> str:
    """Return ``text`` with comments, CDATA and processing instructions blanked out."""
    return _HIDDEN.sub(lambda match: ' ' * len(match.group(0)), text)


def _number(value: float) -> str:
    """Return a float as the shortest text that reads back as the same float."""
    text = repr(float(value))
    return '0' if text in ('0.0', '-0.0') else text


def inertial_element(parameters: ArrayLike, indent: str = '    ', step: str = '  ') -> str:
    """
    Return the ``<inertial>`` element of one body's 10 parameters (consistent), as text.

    The centre of mass is the ``<origin xyz>``, the inertia about it in the
    link's axes (``rpy="0 0 0"``).  Raises ConfigError for inconsistent parameters.
    """
    link = link_of(parameters)
    xyz = ' '.join(_number(c) for c in link.com)
    i = link.inertia
    inner = indent + step
    return (f'<inertial>\n{inner}<origin xyz="{xyz}" rpy="0 0 0"/>\n'
            f'{inner}<mass value="{_number(link.mass)}"/>\n'
            f'{inner}<inertia ixx="{_number(i[0, 0])}" ixy="{_number(i[0, 1])}" '
            f'ixz="{_number(i[0, 2])}" iyy="{_number(i[1, 1])}" iyz="{_number(i[1, 2])}" '
            f'izz="{_number(i[2, 2])}"/>\n{indent}</inertial>')


def _line_indent(text: str, position: int) -> str:
    """Return the white space before ``position`` on its line ('' if text precedes it)."""
    start = text.rfind('\n', 0, position) + 1
    prefix = text[start:position]
    return prefix if not prefix.strip() else ''


def with_inertials(text: str, links: Sequence[Sequence[str]], parameters: ArrayLike) -> str:
    """
    Return URDF ``text`` with the bodies' inertials of ``parameters`` (module docstring).

    ``links`` as :attr:`.urdf.UrdfChain.links` (``links[0]`` the base,
    ``links[i]`` the URDF links of body i, its chain link first);
    ``parameters`` π (10 per body, base to tip), each body physically
    consistent.  Raises :class:`UrdfError` when a link is not found in the
    text, ConfigError for an inconsistent body.
    """
    bodies = [tuple(names) for names in links[1:]]
    p = as_parameters(parameters, len(bodies)).reshape(len(bodies), PER_BODY)
    wanted: dict[str, np.ndarray | None] = {}
    for body, names in zip(p, bodies):
        wanted[names[0]] = body
        for merged in names[1:]:
            wanted[merged] = None
    masked = _masked(text)
    edits: list[tuple[int, int, str]] = []
    found = set()
    for match in _LINK.finditer(masked):
        name = _NAME.search(match.group(0))
        if name is None or name.group(2) not in wanted:
            continue
        link = name.group(2)
        found.add(link)
        body = wanted[link]
        indent = _line_indent(text, match.start())
        if match.group(1):      # <link .../>: no inertial to remove
            if body is not None:
                head = text[match.start():match.end() - 2].rstrip()
                edits.append((match.start(), match.end(),
                              f'{head}>\n{indent}  {inertial_element(body, indent + "  ")}'
                              f'\n{indent}</link>'))
            continue
        close = _CLOSE.search(masked, match.end())
        if close is None:
            raise UrdfError(f'link {link!r}: no </link> after its <link> tag')
        inside = list(_INERTIAL.finditer(masked, match.end(), close.start()))
        if body is None:
            for element in inside:
                start = element.start()
                own_line = _line_indent(text, start)
                end = element.end()
                if own_line and text[end:end + 1] == '\n':
                    start -= len(own_line)
                    end += 1
                edits.append((start, end, ''))
        elif inside:
            first = inside[0]
            own = _line_indent(text, first.start()) or indent + '  '
            inner = re.search(r'\n([ \t]*)<', text[first.start():first.end()])
            step = inner.group(1)[len(own):] if inner and inner.group(1).startswith(own) else ''
            edits.append((first.start(), first.end(),
                          inertial_element(body, own, step or '  ')))
            edits += [(element.start(), element.end(), '') for element in inside[1:]]
        else:
            edits.append((match.end(), match.end(),
                          f'\n{indent}  {inertial_element(body, indent + "  ")}'))
    missing = [name for name in wanted if name not in found]
    if missing:
        raise UrdfError(f'link {missing[0]!r} is not in the URDF text')
    for start, end, replacement in sorted(edits, reverse=True):
        text = text[:start] + replacement + text[end:]
    return text
