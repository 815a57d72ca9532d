"""
Figures of per-joint curves over time, one panel per joint, for the effort tools.

matplotlib is imported only when a figure is drawn (the Agg backend: no display needed).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ..core.model import RobotModel
from ..schema import force_unit


def joint_panels(model: RobotModel, time: np.ndarray,
                 curves: Sequence[tuple[str, np.ndarray, Mapping[str, Any]]], output: Path,
                 height: float = 2.4) -> None:
    """
    Draw ``curves`` per joint over ``time`` [s] into the image file ``output``.

    Each curve is (legend label, values (N, n) in the joints' force units, N or
    N·m, matplotlib line options); one panel of ``height`` inches per joint.
    """
    import matplotlib
    matplotlib.use('Agg')
    from matplotlib import pyplot

    n = model.dof
    figure, axes = pyplot.subplots(n, 1, figsize=(10, height * n), sharex=True, squeeze=False)
    for j, axis in enumerate(axes[:, 0]):
        for label, values, style in curves:
            axis.plot(time, values[:, j], label=label, **style)
        axis.set_ylabel(f'{model.joint_names[j]} [{force_unit(model.chain.joints[j].type)}]')
        axis.grid(True, alpha=0.3)
    axes[0, 0].legend(loc='upper right', fontsize='small', ncol=3)
    axes[-1, 0].set_xlabel('time [s]')
    figure.tight_layout()
    figure.savefig(output)
    pyplot.close(figure)
