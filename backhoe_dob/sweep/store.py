"""A sweep's output folder: the journal finished rows stream to, and the tables.

``DIR/sweep.json``  what the sweep is: its spec, the key of every run (resume checks them)
``DIR/runs.jsonl``  the journal: one JSON row per finished run, appended and flushed as
                    each chunk finishes, so a killed sweep loses only its running chunks;
                    a torn last line (a kill mid-write) is dropped when it is read back
``DIR/results.parquet``, ``DIR/results.csv``  the table of every finished row, rewritten
                    from the journal at the end (also after Ctrl-C)

Parquet cannot be appended to row by row (its footer is written last), hence the journal.
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any, Iterable

from .spec import SpecError

JOURNAL = 'runs.jsonl'
META = 'sweep.json'


class Journal:
    """Append-only JSON-lines file of finished rows."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._f = None

    def read(self) -> list[dict[str, Any]]:
        """The rows written so far; a torn last line is cut off the file."""
        if not self.path.is_file():
            return []
        rows, good = [], 0
        with open(self.path, 'rb') as f:
            data = f.read()
        for line in data.splitlines(keepends=True):
            if not line.endswith(b'\n'):
                break
            try:
                rows.append(json.loads(line))
            except ValueError:
                break
            good += len(line)
        if good != len(data):
            with open(self.path, 'r+b') as f:
                f.truncate(good)
        return rows

    def append(self, rows: Iterable[dict[str, Any]]) -> None:
        """Write rows and push them to the OS (one write per chunk)."""
        if self._f is None:
            self._f = open(self.path, 'a', encoding='utf-8')
        text = ''.join(json.dumps(r, allow_nan=True) + '\n' for r in rows)
        self._f.write(text)
        self._f.flush()
        os.fsync(self._f.fileno())

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None


def previous(out: Path, meta_path: Path, kind: str, *, present: bool,
             resume: bool) -> dict[str, Any] | None:
    """The metadata of the `kind` (a sweep, a study) that `out` already holds, to resume it;
    None when it holds none (``present`` false).  SpecError when it does and ``resume`` was
    not asked, or its metadata is unreadable."""
    if not present:
        return None
    if not resume:
        raise SpecError(f'{out} already holds a {kind}; pass --resume to continue it or '
                        'choose another --out')
    try:
        return json.loads(meta_path.read_text())
    except (OSError, ValueError):
        raise SpecError(f'{out}/{meta_path.name} is missing or unreadable; cannot '
                        'resume') from None


def write_meta(meta_path: Path, meta: dict[str, Any]) -> None:
    """A new output folder with its metadata (written whole or not at all)."""
    meta_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = meta_path.with_suffix('.tmp')
    tmp.write_text(json.dumps(meta, indent=1))
    os.replace(tmp, meta_path)


def prepare(out: Path, meta: dict[str, Any], *, resume: bool) -> list[dict[str, Any]]:
    """Make (or reopen, with ``resume``) an output folder; the rows already finished.

    Raises SpecError when the folder holds another sweep, or results without ``resume``.
    """
    journal = Journal(out / JOURNAL)
    meta_path = out / META
    old = previous(out, meta_path, 'sweep', resume=resume,
                   present=meta_path.is_file() or journal.path.is_file())
    if old is None:
        write_meta(meta_path, meta)
        return []
    if old.get('keys') != meta['keys']:
        raise SpecError(f'{out} holds a different sweep (spec {old.get("spec_path")!r}, '
                        f'{len(old.get("keys", []))} runs): its runs do not match this '
                        'spec; choose another --out')
    return journal.read()


def _cell(v: Any) -> Any:
    """A column value Parquet and CSV both hold: vectors as JSON text."""
    if isinstance(v, (list, tuple, dict)):
        return json.dumps(v)
    return v


def frame(rows: list[dict[str, Any]], inputs: list[str]):
    """The rows as a pandas DataFrame, ordered by run, inputs first."""
    import pandas as pd
    df = pd.DataFrame([{k: _cell(v) for k, v in r.items()} for r in rows])
    if df.empty:
        return df
    df = df.sort_values('run').drop_duplicates('run', keep='last').reset_index(drop=True)
    for col in df.columns:
        if df[col].dtype == object:
            kinds = {type(v) for v in df[col] if v is not None and v == v}
            if len(kinds) > 1:  # e.g. an axis of numbers and vectors: all as text
                df[col] = [None if v is None or v != v else str(v) for v in df[col]]
    first = ['run', 'point', 'repeat', 'seed'] + [c for c in inputs if c in df.columns]
    rest = [c for c in df.columns if c not in first]
    return df[first + rest]


def preload() -> None:
    """Import what `frame` and `write_tables` need (a thread's head start on ~0.5 s)."""
    import pandas  # noqa: F401
    import pyarrow.parquet  # noqa: F401


def write_tables(df, out: Path) -> list[Path]:
    """``results.parquet`` and ``results.csv`` (written to temporary names, then moved)."""
    paths = []
    for name, write in (('results.parquet', lambda p: df.to_parquet(p, index=False)),
                        ('results.csv', lambda p: df.to_csv(p, index=False))):
        path = out / name
        tmp = path.with_name(path.name + '.tmp')
        write(tmp)
        os.replace(tmp, path)
        paths.append(path)
    return paths


def finite(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
