"""
The documentation's references resolve, and its Python examples run.

Read from README.md and doc/*.md, as Markdown text (nothing is rendered):

* every ``prr_dynamics_ros...`` dotted name in code (inline code spans, fenced
  and indented code blocks; ``from prr_dynamics_ros import x`` and
  ``python -m prr_dynamics_ros.tools.x`` included) resolves: the longest
  importable module prefix is imported, the rest taken with ``getattr``.  The
  short forms of inline code (``core.model.RobotModel``, ``schema.TERMS``)
  resolve under the package the same way;
* every relative path in code that starts with a directory of the repository
  or of the package (``core/model.py``, ``benchmarks/bench_core.py``,
  ``config/prr.yaml``, ``doc/``) exists, against the repository root or the
  package directory; ``ros/recording.FLUSH_PERIOD`` names something its
  module defines;
* every ``ros2 run prr_dynamics_ros X`` names a console script of setup.py
  (that colcon installs them is test_package.py's), every
  ``ros2 launch prr_dynamics_ros F`` a file of launch/, and every ``make T``
  in code a target of the Makefile;
* every Markdown link to a local file exists, and its anchor, if any, names a
  heading of the page it links to;
* every fenced ``python`` block runs as written, each in a fresh interpreter
  from the repository root (use ``text`` for a fragment that is not to run).

A failure names the file, the line and the reference.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PACKAGE = 'prr_dynamics_ros'
DOCS = [REPO / 'README.md', *sorted((REPO / 'doc').glob('*.md'))]
#: The first directories of a relative path worth checking (the repository's, the package's).
PATH_ROOTS = {PACKAGE, 'benchmarks', 'config', 'doc', 'launch', 'resource', 'test', 'urdf',
              *(p.name for p in (REPO / PACKAGE).iterdir() if p.is_dir()
                and (p / '__init__.py').is_file())}
#: What a file name ends with; any other ``path.name`` is a module path and a name in it.
EXTENSIONS = {'bag', 'cfg', 'csv', 'db3', 'ini', 'json', 'md', 'mcap', 'parquet', 'pdf', 'png',
              'py', 'sh', 'svg', 'toml', 'txt', 'urdf', 'xml', 'yaml', 'yml'}
#: The package's modules and subpackages that inline code names without the package prefix.
SHORT_FORMS = {p.stem for p in (REPO / PACKAGE).iterdir()
               if (p.suffix == '.py' and p.stem != '__init__') or (p / '__init__.py').is_file()}
#: Short forms that also mean something else (``ros.ament_python``, the standard ``io``):
#: checked only when they go on with a module of the package.
AMBIGUOUS = {'io', 'ros'}
#: A placeholder rather than a name: ``<executable>``, ``TOOL``.
PLACEHOLDER = re.compile(r'<[^>]*>|[A-Z][A-Z_]*')
#: Seconds a Python example may take.
EXAMPLE_TIMEOUT = 180

_DOTTED = re.compile(rf'(?<![\w.:/-]){PACKAGE}(?:\.[A-Za-z_]\w*)+')
_FROM_IMPORT = re.compile(rf'\bfrom\s+({PACKAGE}(?:\.\w+)*)\s+import\s+(\([^)]*\)|[^\n#;]+)')
_RUN_MODULE = re.compile(rf'-m\s+({PACKAGE}(?:\.\w+)*)')
_SHORT = re.compile(r'(?<![\w./:-])([a-z_]+)((?:\.[A-Za-z_]\w*)+)')
_ROS2 = re.compile(rf'\bros2\s+(run|launch)\s+{PACKAGE}\s+([^\s`\'")\]]+)')
_MAKE = re.compile(r'^\s*(?:\$\s+)?(?:[A-Za-z_]\w*=\S*\s+)*make\s+(?:-\S+\s+)*'
                   r'([A-Za-z][\w.-]*)(?=\s|$)')
_LINK = re.compile(r'!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+["\'(][^)]*)?\)')
_REFERENCE_LINK = re.compile(r'^\s{0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s|$)', re.M)
_HEADING = re.compile(r'^ {0,3}#{1,6}\s+(.*?)(?:\s+#+)?\s*$')
_HTML_ANCHOR = re.compile(r'<a\s[^>]*\b(?:name|id)="([^"]+)"')
_FENCE = re.compile(r'^( *)(`{3,}|~{3,})\s*([^\s`]*)')
_SPAN = re.compile(r'(?<!`)(`+)(?!`)((?:[^`\n]|\n(?![ \t]*\n))+?)(?<!`)\1(?!`)')


@dataclass(frozen=True)
class Code:
    """A piece of code in a page: a fenced block (``lang``), an indented block or a span."""

    kind: str          # 'fence', 'indented' or 'span'
    lang: str
    line: int          # of its first character
    text: str


@dataclass(frozen=True)
class Page:
    """A Markdown page split into its code and its prose (code blanked, lines kept)."""

    path: Path
    code: tuple[Code, ...]
    prose: str
    #: The text of each heading, as written (inline code is part of its anchor).
    headings: tuple[str, ...] = ()

    @property
    def name(self) -> str:
        """Return the page's path from the repository root (or as given, outside it)."""
        try:
            return str(self.path.relative_to(REPO))
        except ValueError:
            return str(self.path)


def parse(path: Path, text: str) -> Page:
    """Split ``text`` into fenced blocks, indented blocks, inline code spans and prose."""
    code: list[Code] = []
    prose: list[str] = []
    headings: list[str] = []
    lines = text.split('\n')
    i = 0
    previous_blank = True
    while i < len(lines):
        line = lines[i]
        fence = _FENCE.match(line)
        if fence:
            indent, marker, lang = len(fence.group(1)), fence.group(2), fence.group(3)
            body, start = [], i + 1
            i += 1
            while i < len(lines) and not re.match(
                    rf'^ *{re.escape(marker[0])}{{{len(marker)},}}\s*$', lines[i]):
                body.append(lines[i][indent:] if not lines[i][:indent].strip() else
                            lines[i].lstrip())
                i += 1
            code.append(Code('fence', lang.lower(), start + 1, '\n'.join(body)))
            prose.extend([''] * (i - start + 2))
            i += 1
            previous_blank = False
            continue
        if line.startswith('    ') and line.strip() and previous_blank:
            start = i
            while i < len(lines) and (lines[i].startswith('    ') or not lines[i].strip()):
                i += 1
            while i > start and not lines[i - 1].strip():
                i -= 1
            code.append(Code('indented', '', start + 1,
                             '\n'.join(ln[4:] for ln in lines[start:i])))
            prose.extend([''] * (i - start))
            previous_blank = False
            continue
        heading = _HEADING.match(line)
        if heading:
            headings.append(heading.group(1))
        prose.append(line)
        previous_blank = not line.strip()
        i += 1
    joined = '\n'.join(prose)
    for span in _SPAN.finditer(joined):
        code.append(Code('span', '', joined.count('\n', 0, span.start()) + 1,
                         span.group(2).strip()))
    prose_text = _SPAN.sub(lambda m: re.sub(r'[^\n]', ' ', m.group(0)), joined)
    return Page(path, tuple(code), prose_text, tuple(headings))


def _line_of(code: Code, offset: int) -> int:
    return code.line + code.text.count('\n', 0, offset)


def dotted_references(page: Page) -> list[tuple[int, str, bool]]:
    """Return (line, dotted name, must be a module) of every package name in the code."""
    found = []
    for code in page.code:
        for match in _DOTTED.finditer(code.text):
            found.append((_line_of(code, match.start()), match.group(0).rstrip('.'), False))
        for match in _FROM_IMPORT.finditer(code.text):
            for imported in match.group(2).strip('() \t\n').split(','):
                name = imported.split()[0] if imported.split() else ''   # "x as y": x
                if re.fullmatch(r'[A-Za-z_]\w*', name):
                    found.append((_line_of(code, match.start()), f'{match.group(1)}.{name}',
                                  False))
        for match in _RUN_MODULE.finditer(code.text):
            found.append((_line_of(code, match.start()), match.group(1), True))
        if code.kind == 'span':
            for match in _SHORT.finditer(code.text):
                first, rest = match.group(1), match.group(2)
                if first not in SHORT_FORMS or rest.rsplit('.', 1)[-1] in EXTENSIONS:
                    continue
                if first in AMBIGUOUS and rest.split('.')[1] not in _submodules(first):
                    continue
                found.append((_line_of(code, match.start()), f'{PACKAGE}.{first}{rest}',
                              False))
    return found


def _submodules(package: str) -> set[str]:
    directory = REPO / PACKAGE / package
    return {p.stem for p in directory.iterdir() if p.suffix == '.py' or
            (p / '__init__.py').is_file()}


def resolve(name: str, module: bool = False) -> str | None:
    """Say why dotted ``name`` fails to import or look up; ``None`` when it is found."""
    parts = name.split('.')
    for count in range(len(parts), 0, -1):
        prefix = '.'.join(parts[:count])
        try:
            found = importlib.import_module(prefix)
        except ModuleNotFoundError as error:
            if error.name and (prefix == error.name or prefix.startswith(error.name + '.')):
                continue
            return f'importing {prefix}: {error}'
        except Exception as error:   # noqa: BLE001 - the docs name a module that fails
            return f'importing {prefix}: {type(error).__name__}: {error}'
        if module and count < len(parts):
            return f'{name} is not a module ({prefix} is the longest that imports)'
        for attribute in parts[count:]:
            try:
                found = getattr(found, attribute)
            except AttributeError:
                return f'{prefix} has no {attribute!r}'
            prefix = f'{prefix}.{attribute}'
        return None
    return f'no module {parts[0]!r}'


def _tokens(code: Code) -> list[tuple[int, str]]:
    """Return (line, token) for the words of ``code``, quotes and punctuation stripped."""
    return [(_line_of(code, match.start()), match.group(0).strip('\'"`(),;:[]{}').rstrip('.'))
            for match in re.finditer(r'[^\s=]+', code.text)]


def path_problem(token: str) -> str | None:
    """Return why a path-like ``token`` does not resolve; ``None`` if it does or is no path."""
    if '/' not in token or token.startswith(('/', '.', '~', '$')) or '://' in token \
            or re.search(r'[<>*{}$|]|\.\.\.', token) or token.split('/')[0] not in PATH_ROOTS:
        return None
    if not re.fullmatch(r'[\w.+-]+(?:/[\w.+-]+)*/?', token):
        return None
    last = token.rstrip('/').rsplit('/', 1)[-1]
    head, dot, tail = last.partition('.')
    if dot and tail.rsplit('.', 1)[-1] not in EXTENSIONS \
            and re.fullmatch(r'[A-Za-z_][\w.]*', tail):
        # ``ros/recording.FLUSH_PERIOD``: a module's path and a name in it.
        directory = token.rstrip('/').rsplit('/', 1)[0] if '/' in token else ''
        module_path = f'{directory}/{head}'
        for base in (REPO, REPO / PACKAGE):
            if (base / f'{module_path}.py').is_file():
                dotted = (base / module_path).relative_to(REPO).as_posix().replace('/', '.')
                problem = resolve(f'{dotted}.{tail}')
                return None if problem is None else f'{token}: {problem}'
        return f'{token}: no module {module_path}.py in the repository or the package'
    if any((base / token).exists() for base in (REPO, REPO / PACKAGE)):
        return None
    return f'{token}: no such file or directory in the repository or {PACKAGE}/'


def console_scripts() -> set[str]:
    """Return the console scripts of setup.py, read from its source."""
    tree = ast.parse((REPO / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == 'console_scripts':
                    return {entry.value.split('=')[0].strip() for entry in value.elts}
    raise AssertionError('setup.py declares no console_scripts')


def make_targets() -> set[str]:
    """Return the targets of the Makefile."""
    targets = set()
    for line in (REPO / 'Makefile').read_text().splitlines():
        match = re.match(r'^([A-Za-z0-9_.\- ]+):(?!=)', line)
        if match:
            targets.update(match.group(1).split())
    return targets - {'.PHONY'}


def command_problems(page: Page) -> list[str]:
    """Return the ``ros2 run``/``ros2 launch``/``make`` commands that name nothing."""
    targets = make_targets()
    known = {'run': (console_scripts(), 'console script in setup.py'),
             'launch': ({p.name for p in (REPO / 'launch').iterdir()}, 'file in launch/')}

    def ros2(text: str, line_of) -> list[str]:
        return [f'{page.name}:{line_of(match.start())}: ros2 {match.group(1)} {PACKAGE} '
                f'{match.group(2)}: no such {known[match.group(1)][1]}'
                for match in _ROS2.finditer(text)
                if match.group(2) not in known[match.group(1)][0]
                and not PLACEHOLDER.fullmatch(match.group(2))]

    problems = ros2(page.prose, lambda offset: page.prose.count('\n', 0, offset) + 1)
    for code in page.code:
        problems += ros2(code.text, lambda offset, code=code: _line_of(code, offset))
        for offset, line in _lines(code.text):
            match = _MAKE.match(line)
            if match and match.group(1) not in targets \
                    and not PLACEHOLDER.fullmatch(match.group(1)):
                problems.append(f'{page.name}:{_line_of(code, offset)}: make '
                                f'{match.group(1)}: no such target in the Makefile')
    return problems


def _lines(text: str) -> list[tuple[int, str]]:
    offsets, position = [], 0
    for line in text.split('\n'):
        offsets.append((position, line))
        position += len(line) + 1
    return offsets


def slug(heading: str) -> str:
    """Return GitHub's anchor of a heading's text (without the -1, -2 of repeats)."""
    text = re.sub(r'!?\[([^\]]*)\]\([^)]*\)', r'\1', heading)
    text = re.sub(r'[`*]|<[^>]+>', '', text).strip().lower()
    return re.sub(r'[^\w\- ]', '', text).replace(' ', '-')


def anchors(page: Page) -> set[str]:
    """Return the anchors of a page: its headings' (repeats numbered) and HTML ones."""
    found: set[str] = set()
    counts: dict[str, int] = {}
    for heading in page.headings:
        base = slug(heading)
        count = counts.get(base, 0)
        counts[base] = count + 1
        found.add(base if count == 0 else f'{base}-{count}')
    found.update(_HTML_ANCHOR.findall(page.prose))
    return found


def link_problems(page: Page) -> list[str]:
    """Return the links to local files (and anchors) that do not resolve."""
    problems = []
    matches = [*_LINK.finditer(page.prose), *_REFERENCE_LINK.finditer(page.prose)]
    for match in matches:
        target = match.group(1)
        line = page.prose.count('\n', 0, match.start()) + 1
        if re.match(r'^[A-Za-z][\w+.-]*:', target):
            continue   # https:, mailto:, package:
        file_part, _, anchor = target.partition('#')
        destination = (page.path.parent / file_part).resolve() if file_part else page.path
        if not destination.exists():
            problems.append(f'{page.name}:{line}: link to {target}: no such file')
            continue
        if anchor and destination.suffix == '.md':
            linked = page if destination == page.path.resolve() or not file_part else \
                parse(destination, destination.read_text())
            if anchor not in anchors(linked):
                problems.append(f'{page.name}:{line}: link to {target}: no heading '
                                f'#{anchor} in {destination.name}')
    return problems


def reference_problems(page: Page) -> list[str]:
    """Return every dotted name and path in the page's code that does not resolve."""
    problems, seen = [], set()
    # A name that must be a module first, so that its problem is the one said.
    for line, name, module in sorted(dotted_references(page), key=lambda r: (*r[:2], not r[2])):
        problem = None if (line, name) in seen else resolve(name, module)
        if problem is not None:
            seen.add((line, name))
            problems.append(f'{page.name}:{line}: {name}: {problem}')
    for code in page.code:
        for line, token in _tokens(code):
            problem = path_problem(token)
            if problem is not None:
                problems.append(f'{page.name}:{line}: {problem}')
    return sorted(set(problems), key=lambda p: (int(p.split(':')[1]), p))


def python_blocks(page: Page) -> list[Code]:
    """Return the fenced ``python`` blocks of a page."""
    return [code for code in page.code if code.kind == 'fence' and code.lang in ('python', 'py')]


def run_block(code: str) -> str | None:
    """Run ``code`` in a fresh interpreter from the repository root; return why it failed."""
    env = {**os.environ, 'MPLBACKEND': 'Agg',
           'PYTHONPATH': os.pathsep.join(filter(None, [str(REPO), os.environ.get('PYTHONPATH')]))}
    try:
        result = subprocess.run([sys.executable, '-c', code], cwd=REPO, env=env,
                                capture_output=True, text=True, timeout=EXAMPLE_TIMEOUT)
    except subprocess.TimeoutExpired:
        return f'did not end within {EXAMPLE_TIMEOUT} s'
    if result.returncode != 0:
        return f'exit {result.returncode}:\n{result.stderr[-3000:]}'
    return None


def _page(path: Path) -> Page:
    return parse(path, path.read_text())


PAGES = {str(path.relative_to(REPO)): path for path in DOCS}
EXAMPLES = [(name, code) for name, path in PAGES.items() for code in python_blocks(_page(path))]


@pytest.mark.parametrize('name', PAGES)
def test_code_references_resolve(name):
    problems = reference_problems(_page(PAGES[name]))
    assert not problems, '\n'.join(problems)


@pytest.mark.parametrize('name', PAGES)
def test_commands_name_executables_launch_files_and_make_targets(name):
    problems = command_problems(_page(PAGES[name]))
    assert not problems, '\n'.join(problems)


@pytest.mark.parametrize('name', PAGES)
def test_local_links_resolve(name):
    problems = link_problems(_page(PAGES[name]))
    assert not problems, '\n'.join(problems)


@pytest.mark.parametrize('name, code', EXAMPLES,
                         ids=[f'{name}:{code.line}' for name, code in EXAMPLES])
def test_python_examples_run(name, code):
    problem = run_block(code.text)
    assert problem is None, f'{name}:{code.line}: the python block {problem}'


PLANTED = '''\
# A page

## Second `heading`

Good: `prr_dynamics_ros.core.model.RobotModel`, `core.model.RobotModel`, `schema.py`,
`ros/recording.FLUSH_PERIOD`, `config/prr.yaml`, `doc/`, `/inverse_dynamics/torque`,
`io.BytesIO`, `make demo`, [a link](planted.md#second-heading), [web](https://example.org),
[self](#a-page). In prose, make sure nothing is taken for a target.

Bad: `prr_dynamics_ros.core.model.NoSuchName`, `core.no_such_module`,
`ros/recording.NO_SUCH_NAME`, `core/no_such_file.py`, `PRR_DYNAMICS_COMPILE=1 make no-such-target`,
[broken](no_such_page.md), [anchor](#no-such-heading), `python -m prr_dynamics_ros.schema.TERMS`.

    ros2 run prr_dynamics_ros process_bag IN OUT
    ros2 run prr_dynamics_ros <executable>
    make TARGET
    ros2 run prr_dynamics_ros no_such_executable
    ros2 launch prr_dynamics_ros no_such.launch.py

```python
from prr_dynamics_ros import load_robot, no_such_export
```

```python
raise SystemExit(3)
```
'''


def _what(problems: list[str]) -> list[tuple[int, str]]:
    """Return (line, reference) of each problem ``file:line: reference: why``."""
    return sorted((int(p.split(':')[1]), p.split(': ', 2)[1]) for p in problems)


def test_each_check_reports_a_planted_error_and_no_good_reference(tmp_path):
    path = tmp_path / 'planted.md'
    path.write_text(PLANTED)
    page = _page(path)
    references = reference_problems(page)
    assert all(p.startswith(f'{path}:') for p in references)
    assert _what(references) == [
        (10, 'prr_dynamics_ros.core.model.NoSuchName'),
        (10, 'prr_dynamics_ros.core.no_such_module'),
        (11, 'core/no_such_file.py'), (11, 'ros/recording.NO_SUCH_NAME'),
        (12, 'prr_dynamics_ros.schema.TERMS'), (21, 'prr_dynamics_ros.no_such_export')], references
    commands = command_problems(page)
    assert _what(commands) == [(11, 'make no-such-target'),
                               (17, 'ros2 run prr_dynamics_ros no_such_executable'),
                               (18, 'ros2 launch prr_dynamics_ros no_such.launch.py')], commands
    links = link_problems(page)
    assert _what(links) == [(12, 'link to #no-such-heading'),
                            (12, 'link to no_such_page.md')], links
    blocks = python_blocks(page)
    assert [code.line for code in blocks] == [21, 25]
    assert 'no_such_export' in run_block(blocks[0].text)
    assert run_block(blocks[1].text).startswith('exit 3')
    assert run_block(f'import os, prr_dynamics_ros; assert os.getcwd() == {str(REPO)!r}') is None


#: Runs a benchmark's module (not its main) as ``python benchmarks/X.py`` would, then
#: imports the package: the copy found must be this repository's.
_BENCHMARK_FINDS_THE_PACKAGE = """
import importlib, runpy, sys
runpy.run_path(sys.argv[1], run_name='not_main')
try:
    print(importlib.import_module('prr_dynamics_ros').__file__)
except ImportError as error:
    print(repr(error))
"""


def test_benchmarks_run_by_hand_find_the_package(tmp_path):
    """``python benchmarks/bench_X.py``, as doc/performance.md gives it: outside ``make``."""
    env = {k: v for k, v in os.environ.items() if k != 'PYTHONPATH'}
    scripts = sorted((REPO / 'benchmarks').glob('bench_*.py'))
    runs = {script.name: subprocess.Popen(
        # sys.path[0] is the script's directory, as for ``python script``
        [sys.executable, '-c', f'import sys; sys.path[0] = {str(script.parent)!r}\n'
         + _BENCHMARK_FINDS_THE_PACKAGE, str(script)],
        cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for script in scripts}
    found = {}
    for name, run in runs.items():
        out, err = run.communicate(timeout=300)
        found[name] = out.strip() if run.returncode == 0 else err.strip().splitlines()[-1]
    wrong = {name: where for name, where in found.items()
             if where != str(REPO / 'prr_dynamics_ros' / '__init__.py')}
    assert not wrong, wrong
