"""The report renders every table and figure from metrics dicts, with or without preset experiments."""

from nodempc.config import Params
from nodempc.report import findings, presets_section, render


def _metrics():
    train = {m: {"parameters": 10, "test_mse": 1e-5, "test_mse_std": 1e-6, "test_mse_reset": 1e-6, "test_mse_energy_bounded": 2e-5,
                 "macs_per_step": 1000.0 * (i + 1), "best_iteration": [100]} for i, m in enumerate(("gru", "mlp", "node"))}
    h = {"valid_horizon": 40.0, "valid_horizon_std": 2.0, **{f"angle_err_{k}": 0.01 * k for k in (1, 10, 25, 50, 100)}}
    horizon = {m: {s: dict(h) for s in ("reset", "energy_bounded", "swing_up")} for m in ("gru", "mlp", "node", "exact_0.01")}
    c = {"episodes": 20, "success_rate": 1.0, "success_rate_ci95": [0.84, 1.0], "mean_steps": 68.0, "median_steps": 67.0,
         "mean_steps_ci95": [66.0, 70.0], "mean_return": -67.0, "mean_return_ci95": [-70.0, -64.0]}
    mpc = {n: dict(c) for n in ("oracle", "gru", "mlp", "node", "random")}
    mpc["node"].update(mean_steps=74.8, mean_steps_ci95=[72.0, 77.6])
    return train, horizon, mpc


def test_render_has_every_section_and_figure():
    train, horizon, mpc = _metrics()
    text = render(Params().model_dump(), train, horizon, mpc, figures="../metrics/figures")
    for needle in ("## Training", "## Open-loop prediction", "### Set `swing_up`", "## Swing-up MPC", "## Findings", "## Params",
                   "../metrics/figures/horizon/error.png", "../metrics/figures/mpc/node.gif", "figures/learning_curves.png"):
        assert needle in text
    assert "QR-DQN -69.1" in text


def test_findings_compare_with_the_oracle():
    train, horizon, mpc = _metrics()
    lines = "\n".join(findings(train, horizon, mpc, "rk4"))
    assert "+10.0% vs the oracle's 68.0" in lines  # node: 74.8 steps against 68.0
    assert "3,000 multiply-accumulates per prediction step, 1.5x the MLP's 2,000 and 3.0x the GRU's" in lines
    assert "rk4 solver evaluates the network 4 times in sequence per step" in lines
    assert "`reset` ties with the best other (gru, +0 steps" in lines
    assert "trails the gru (74.8 vs 68.0 mean steps)" in lines
    assert "longest: gru, mlp, node" in lines  # ties are named, not broken
    mpc["oracle_report"] = dict(mpc["random"], success_rate=0.4, median_steps=500.0)
    assert "reaches the line in 40% of 20 episodes within 500 median steps" in "\n".join(findings(train, horizon, mpc))


def test_presets_section_table_and_figures():
    train, horizon, mpc = _metrics()
    params = Params().model_dump()
    runs = {"as-reported": {"params": params, "horizon": horizon, "mpc": {"oracle": mpc["oracle"]}},
            "default (this run)": {"params": params, "horizon": horizon, "mpc": mpc}}
    text = "\n".join(presets_section(runs, {"as-reported": "the report's code"}, "../presets/results"))
    assert "| `as-reported` | 100% / 68.0 | - | - | - | - | - |" in text
    assert "| `default (this run)` | +0 / +0 / +0 | +0 / +0 / +0 | +0 / - / - / - | +0 / - / - / - |" in text
    assert "../presets/results/as-reported/metrics/figures/horizon/traj_reset.png" in text
