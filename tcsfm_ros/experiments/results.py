"""Results of the paper's experiments and their writers: markdown tables, JSON and PNG plots.

Each experiment module registers its plot with :func:`plotter`; :func:`write_result` writes
``NAME.md``, ``NAME.png`` and ``NAME.json``.
"""

from dataclasses import dataclass, field
import json
import math
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence

import numpy as np

from tcsfm_ros.experiments.pairs import PathLike

#: The experiments, by the name that names their files.
EXPERIMENTS = ('iterations', 'frame-skip', 'perturbation', 'depth-scale', 'loss-curves')
#: ``{experiment name: plot(plt, series) -> figure}``, filled by :func:`plotter`.
PLOTTERS: Dict[str, Callable] = {}


def plotter(name: str):
    """Register the decorated ``plot(plt, series) -> figure`` as experiment ``name``'s plot."""
    def register(function):
        PLOTTERS[name] = function
        return function
    return register


# -- results and writers ---------------------------------------------------------------------

@dataclass
class Table:
    """A markdown table: a caption, column names, rows of values, one format per column."""

    caption: str
    columns: Sequence[str]
    rows: List[Sequence[Any]]
    formats: Sequence[str]

    def markdown(self) -> str:
        """Return GitHub markdown: the caption in bold, then the table."""
        def cell(text: str) -> str:
            return text.replace('|', '\\|')

        lines = [f'**{self.caption}**', '',
                 '| ' + ' | '.join(cell(c) for c in self.columns) + ' |',
                 '|' + '---|' * len(self.columns)]
        for row in self.rows:
            cells = []
            for value, fmt in zip(row, self.formats):
                if value is None or (isinstance(value, float) and math.isnan(value)):
                    cells.append('–')
                else:
                    cells.append(cell(fmt.format(value)))
            lines.append('| ' + ' | '.join(cells) + ' |')
        return '\n'.join(lines)


@dataclass
class ExperimentResult:
    """What one experiment measured.

    Attributes:
        name: one of :data:`EXPERIMENTS`; names the files.
        title: heading.
        summary: markdown paragraph: what was run, on what, and how to read it.
        tables: the tables.
        series: plain data the plot draws (also written to the JSON file).
        records: per-pair plain data (JSON only).
        seconds: wall time.

    """

    name: str
    title: str
    summary: str
    tables: List[Table]
    series: Dict[str, Any]
    records: List[Dict[str, Any]] = field(default_factory=list)
    seconds: float = 0.0

    def markdown(self) -> str:
        """Return the result as a markdown document (heading, summary, tables)."""
        parts = [f'## {self.title}', '', self.summary, '']
        for table in self.tables:
            parts += [table.markdown(), '']
        parts.append(f'Plot: `{self.name}.png`. Wall time {self.seconds:.0f} s.')
        return '\n'.join(parts) + '\n'


def write_result(result: ExperimentResult, folder: PathLike) -> Dict[str, Path]:
    """Write ``NAME.md``, ``NAME.png`` and ``NAME.json`` into ``folder``; return the paths."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = {'md': folder / f'{result.name}.md', 'png': folder / f'{result.name}.png',
             'json': folder / f'{result.name}.json'}
    paths['md'].write_text(result.markdown())
    write_plot(result, paths['png'])
    paths['json'].write_text(json.dumps(
        {'name': result.name, 'title': result.title, 'seconds': result.seconds,
         'tables': [{'caption': t.caption, 'columns': list(t.columns),
                     'rows': [list(r) for r in t.rows]} for t in result.tables],
         'series': result.series, 'records': result.records}, indent=1, default=_plain))
    return paths


def _plain(value):
    """JSON fallback for numpy scalars and arrays."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f'{type(value).__name__} is not JSON serialisable')


def write_plot(result: ExperimentResult, path: PathLike) -> None:
    """Draw ``result.series`` with matplotlib (Agg backend) into a small PNG at ``path``."""
    try:
        import matplotlib
    except ImportError as error:
        raise RuntimeError('the experiment plots need matplotlib (pip install matplotlib)') \
            from error
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    figure = PLOTTERS[result.name](plt, result.series)
    figure.suptitle(result.title, fontsize=10)
    figure.tight_layout()
    figure.savefig(str(path), dpi=80)
    plt.close(figure)


def mean(values) -> float:
    """Mean of the finite values (NaN when there are none)."""
    values = np.asarray(list(values), dtype=np.float64)
    values = values[np.isfinite(values)]
    return float(values.mean()) if values.size else float('nan')


def clock(progress: Optional[Callable[[str], None]], message: str) -> None:
    if progress is not None:
        progress(message)
