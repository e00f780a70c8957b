r"""Table I: open-loop end-effector RMSE over 1 s on the held-out windows, for every model kind.

Every model is scored by the same code, :func:`gnnmpc_lite.data.open_loop_rmse` on
:func:`gnnmpc_lite.data.windows` of the held-out set (100 windows of 1 s): GNN and MLP roll out the plant's node
states (a memory model its network on the recorded inputs' memory features); the delay models (Koopman, SSM) through :meth:`~gnnmpc_lite.baselines.embedding.DelayModel.plant_view`, starting from the
window's first measurement with the delays reconstructed from its velocity (:mod:`gnnmpc_lite.baselines.embedding`).
"""

from __future__ import annotations

from pathlib import Path

from ._checks import same_period

__all__ = ["PAPER_TABLE_I", "SHIPPED_MODELS", "table_one", "format_table", "label_of", "shipped_paths"]

#: Table I of Eberhard et al. (hardware trunk, 100 held-out trajectories of 1 s), mm: (mean, std or None).
PAPER_TABLE_I = {"GNN": (1.38, 0.76), "Koopman": (1.16, None), "SSM (optimal projection)": (2.88, None),
                 "MLP": (3.59, None), "SSM (orthogonal projection)": (3.67, None)}

#: The shipped model files in ``data/``, in Table I order.
SHIPPED_MODELS = (("GNN", "trunk_gnn.npz"), ("MLP", "trunk_mlp.npz"), ("Koopman", "trunk_koopman.npz"),
                  ("SSM (orthogonal projection)", "trunk_ssm_orth.npz"),
                  ("SSM (optimal projection)", "trunk_ssm_opt.npz"))


def label_of(model) -> str:
    """The Table I row name of a loaded model."""
    kind = getattr(model, "kind", "gnn")
    if hasattr(model, "feature_dataset"):  # a node model with the actuator memory (gnnmpc_lite.gnn.memory)
        return {"gnn": "GNN", "mlp": "MLP"}[kind] + " + memory"
    if kind == "ssm":
        return f"SSM ({model.projection} projection)"
    return {"gnn": "GNN", "mlp": "MLP", "koopman": "Koopman"}[kind]


def table_one(model_paths, data_path, window_s: float = 1.0, plant=None) -> list[dict]:
    """One row per model file: ``label, file, windows, mean_mm, std_mm, paper`` (paper entry or ``None``) and
    ``rmse_mm (W,)``. A model whose ``dt`` differs from the dataset's is refused by name; with ``plant`` every model
    is first moved onto its graph (:func:`~gnnmpc_lite.registry.on_plant`)."""
    from .data import load_dataset, open_loop_rmse, open_loop_view, windows
    from .registry import load_any

    ds = load_dataset(data_path)
    xs, us = windows(ds, int(round(window_s / ds.dt)))
    rows = []
    for path in model_paths:
        model = load_any(path, plant)
        if not same_period(model.dt, ds.dt):
            raise ValueError(f"model {path} has dt={model.dt} s but dataset {data_path} has dt={ds.dt} s")
        view, (xw, uw) = open_loop_view(model), (xs, us)
        if hasattr(model, "feature_dataset"):  # a memory model: its network on the features of the recorded inputs
            xw, uw = windows(model.feature_dataset(ds), int(round(window_s / ds.dt)))
        e = 1e3 * open_loop_rmse(view, xw, uw)
        label = label_of(model)
        rows.append({"label": label, "file": Path(path).name, "windows": int(e.size), "mean_mm": float(e.mean()),
                     "std_mm": float(e.std()), "paper": PAPER_TABLE_I.get(label), "rmse_mm": e})
    return rows


def format_table(rows, paper: bool = True) -> str:
    """Table I as text (one row per file, the file name first), with the paper's hardware figures beside ours
    (``paper=False``: without that column, for a robot other than the trunk)."""
    out = [f"{'file':<22}{'model':<30}{'windows':>8}{'EE RMSE 1 s [mm]':>20}" + (f"{'paper [mm]':>16}" if paper else "")]
    for r in rows:
        p = r["paper"]
        col = "-" if p is None else (f"{p[0]:.2f}" + ("" if p[1] is None else f" +- {p[1]:.2f}"))
        out.append(f"{r['file']:<22}{r['label']:<30}{r['windows']:>8}{r['mean_mm']:>12.2f} +- {r['std_mm']:<5.2f}"
                   + (f"{col:>16}" if paper else "").rstrip())
    return "\n".join(out)


def shipped_paths(data_dir) -> list[Path]:
    """The shipped model files that exist in ``data_dir``, in Table I order."""
    return [Path(data_dir) / f for _, f in SHIPPED_MODELS if (Path(data_dir) / f).is_file()]

