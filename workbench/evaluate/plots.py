"""Plot helpers the notebooks use (plotly, imported when called)."""

from __future__ import annotations

import pandas as pd


def plot_pr_curves(curves: pd.DataFrame, title: str = "Precision-recall"):
    """Precision against recall, one line per class (and IoU threshold when several).

    ``curves``: a long table with class, recall, precision (and optionally iou_threshold),
    as returned by ``CocoEvalResult.pr_curves`` or ``VocResult.pr_curves``.
    """
    import plotly.graph_objects as go  # heavy: loaded on first use, so importing this module stays cheap

    missing = [c for c in ("class", "recall", "precision") if c not in curves.columns]
    if missing:
        raise ValueError(f"plot_pr_curves: missing columns {missing}")
    figure = go.Figure()
    keys = (
        ["class", "iou_threshold"]
        if "iou_threshold" in curves.columns and curves["iou_threshold"].nunique() > 1
        else ["class"]
    )
    for key, part in curves.groupby(keys, sort=True):
        label = " @ ".join(str(k) for k in (key if isinstance(key, tuple) else (key,)))
        figure.add_trace(
            go.Scatter(
                x=part["recall"], y=part["precision"], mode="lines", name=label, line_shape="hv"
            )
        )
    figure.update_layout(
        title=title,
        xaxis_title="recall",
        yaxis_title="precision",
        xaxis_range=[0, 1],
        yaxis_range=[0, 1.05],
    )
    return figure
