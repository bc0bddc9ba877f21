"""The README and docs/ stay true to the code.

docs/parameters.md is generated from the parameter table and must be up to date; every
link and every repository path the docs name must exist; every test they cite must exist;
the README stays a newcomer's page; and every ``backhoe-dob`` example runs as written
(the ``ros2`` ones: ``test_ros2_cli.py``).
"""
from __future__ import annotations

from pathlib import Path
import re
import subprocess

import pytest

from backhoe_dob import paramdoc
from backhoe_dob.core.config import PARAMS, preset_names
from rosproc import REPO_ROOT, allocate_domain_id, ros_env

from .examples import DOCS, examples, kind

README = REPO_ROOT / 'README.md'


def test_parameter_doc_is_generated_from_the_current_table():
    assert paramdoc.DOC.read_text() == paramdoc.render(), \
        'docs/parameters.md is stale: run .venv/bin/python -m backhoe_dob.paramdoc --write'


def test_topic_table_is_generated_from_the_topics_module():
    from backhoe_dob.topics import TOPICS
    assert paramdoc.TOPIC_DOC.read_text() == paramdoc.topic_doc_text(), \
        'docs/ros2.md\'s topic table is stale: run .venv/bin/python -m backhoe_dob.paramdoc --write'
    for topic in TOPICS:
        assert f'| `{topic.name}` |' in paramdoc.TOPIC_DOC.read_text()


def test_parameter_doc_lists_every_parameter_with_its_type_and_every_preset():
    text = paramdoc.DOC.read_text()
    for spec in PARAMS:
        row = next((ln for ln in text.splitlines() if ln.startswith(f'| `{spec.name}` |')),
                   None)
        assert row is not None, spec.name
        assert f' {paramdoc._KIND[spec.kind]} ' in row, (spec.name, row)
        assert ('*Read-only.*' in row) == spec.read_only, (spec.name, row)
    for preset in preset_names():
        assert f'| `{preset}` |' in text


def test_the_launch_table_lists_every_argument_and_every_preset():
    # it lacked cycle, and its preset row the two dig-swing-dump presets
    launch = (REPO_ROOT / 'launch' / 'backhoe_dob.launch.py').read_text()
    table = (REPO_ROOT / 'docs' / 'ros2.md').read_text().split('## Launch')[1].split('\n## ')[0]
    for name in re.findall(r"DeclareLaunchArgument\('(\w+)'", launch):
        assert f'| `{name}` |' in table, f'docs/ros2.md\'s launch table lacks {name}'
    row = next(ln for ln in table.splitlines() if ln.startswith('| `preset` |'))
    for preset in preset_names():
        assert f'`{preset}`' in row, preset


def test_readme_is_a_newcomers_page_that_links_every_doc():
    text = README.read_text()
    assert len(text.splitlines()) < 150
    assert 'make demo' in text and 'make test' in text
    for section in ('## Two commands', '## The graph', '## Running it', '## Where to read on'):
        assert section in text
    for doc in sorted((REPO_ROOT / 'docs').glob('*.md')):
        assert f'(docs/{doc.name})' in text, f'README does not link docs/{doc.name}'


def test_layout_lists_every_package_folder_and_module():
    """docs/layout.md cannot go stale silently: every folder of the package (and of the
    tests) and every top-level module is on it."""
    text = (REPO_ROOT / 'docs' / 'layout.md').read_text()
    src = REPO_ROOT / 'backhoe_dob'
    folders = sorted(p for p in src.rglob('*') if p.is_dir() and p.name != '__pycache__'
                     and (any(p.glob('*.py')) or p.name == 'web'))
    for folder in folders:
        assert f'{folder.relative_to(REPO_ROOT)}/' in text, f'layout.md lacks {folder}'
    for module in sorted(src.glob('*.py')):
        if module.name != '__init__.py':
            assert module.name in text, f'layout.md lacks {module.name}'
    for sub in sorted(p for p in (REPO_ROOT / 'test').iterdir()
                      if p.is_dir() and p.name != '__pycache__' and any(p.glob('*.py'))):
        assert f'{sub.name}/' in text, f'layout.md lacks test/{sub.name}/'
    for core in sorted((src / 'core').rglob('*.py')):
        if core.name != '__init__.py':
            assert core.stem in text, f'layout.md lacks core/{core.relative_to(src / "core")}'


def test_cli_doc_lists_every_subcommand_and_how_run_starts_nodes():
    from backhoe_dob.cli import COMMANDS
    text = (REPO_ROOT / 'docs' / 'cli.md').read_text()
    for name in COMMANDS:
        assert re.search(rf'^\| `{name}\b', text, flags=re.M), f'cli.md lacks {name}'
    assert 'backhoe_dob.nodes.entry' in text  # what run starts without an install


def _anchors(path: Path) -> set[str]:
    """GitHub's heading anchors of a markdown file, and explicit ``<a id>`` ones."""
    text = path.read_text()
    out = set(re.findall(r'<a id="([^"]+)"', text))
    for heading in re.findall(r'^#+ (.+)$', text, flags=re.M):
        heading = re.sub(r'<[^>]+>', '', heading).strip().lower()
        slug = re.sub(r'[^\w\- ]', '', heading).replace(' ', '-')
        out.add(slug)
    return out


@pytest.mark.parametrize('doc', DOCS, ids=lambda p: p.name)
def test_every_relative_link_and_anchor_resolves(doc):
    text = doc.read_text()
    for target in re.findall(r'\]\(([^)\s]+)\)', text):
        if re.match(r'[a-z]+://', target):
            continue
        path, _, anchor = target.partition('#')
        dest = (doc.parent / path).resolve() if path else doc
        assert dest.exists(), f'{doc.name}: broken link {target}'
        if anchor and dest.suffix == '.md':
            assert anchor in _anchors(dest), f'{doc.name}: no anchor #{anchor} in {dest.name}'


_PATH = re.compile(r'`((?:bench|test|config|backhoe_dob|docs|launch|bags)/[^`\s:]+)')


@pytest.mark.parametrize('doc', DOCS, ids=lambda p: p.name)
def test_every_repository_path_and_test_named_in_the_docs_exists(doc):
    text = doc.read_text()
    for rel in _PATH.findall(text):
        rel = rel.rstrip('.,;)')
        if '<' in rel or '*' in rel:
            continue  # a pattern (bags/backhoe_<time>, test/core/test_*.py)
        assert (REPO_ROOT / rel).exists(), f'{doc.name} names {rel}, which does not exist'
    tests = ''.join(p.read_text() for p in (REPO_ROOT / 'test').rglob('test_*.py'))
    for name in set(re.findall(r'`(test_\w+)`', text)):  # a whole code span: a test's name
        assert f'def {name}' in tests, f'{doc.name} cites {name}, which no test defines'


def test_every_docs_example_is_one_the_tests_run():
    unknown = [(f, c) for f, c in examples() if kind(c) == 'unknown']
    assert unknown == [], 'add these examples to test/roscli/examples.py and a test'


CLI_EXAMPLES = sorted({c for _, c in examples() if kind(c) == 'cli'})


@pytest.mark.ros
@pytest.mark.parametrize('command', CLI_EXAMPLES)
def test_backhoe_dob_example_runs_as_written(command, tmp_path):
    assert command.startswith('.venv/bin/python -m backhoe_dob.cli '), \
        'examples use the interpreter make demo / make test set up'
    # from a fresh directory that looks like the repository root to the command
    (tmp_path / '.venv').symlink_to(REPO_ROOT / '.venv')
    env = ros_env(allocate_domain_id())
    r = subprocess.run(['bash', '-c', command], cwd=tmp_path, env=env, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, f'{command}\n{r.stdout[-2000:]}{r.stderr[-2000:]}'
    assert 'Traceback' not in r.stderr
    assert 'RMS error' in r.stdout or '"position_rms_rad"' in r.stdout, r.stdout[-2000:]
    if '--plots' in command:
        out = tmp_path / command.split('--plots ')[1].split()[0]
        assert len(list(out.rglob('*.png'))) == 4, sorted(out.rglob('*'))

