"""Pixels: Acrobot-v1's own frames, their file, the autoencoder and the latent space (tiny 16x16 frames)."""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
import yaml

from nodempc.data.table import DataError
from nodempc.pixels import frames as F
from nodempc.pixels.autoencoder import AutoencoderConfig, ConvAutoencoder, to_input, train_autoencoder
from nodempc.pixels.latent import AngleProbe, HeadConfig, LatentCodec, TerminationHead, sequence_model, train_probe, train_termination
from nodempc.plants import acrobot


def _episodes(n: int, steps: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    s = np.empty((n, steps + 1, 4))
    s[:, 0] = rng.uniform(-1, 1, (n, 4)) * np.array([np.pi, np.pi, 4, 8])
    a = rng.integers(0, 3, (n, steps))
    for t in range(steps):
        s[:, t + 1] = acrobot.step(s[:, t], a[:, t])
    return s, a


@pytest.fixture(scope="module")
def tiny() -> F.FrameEpisodes:
    s, a = _episodes(6, 20, 0)
    return F.frame_episodes(s, a, range(6), 16)


def test_frames_are_the_env_drawing_of_the_angles_alone(tiny):
    fr = tiny.frames
    assert fr.shape == (6, 21, 16, 16) and fr.dtype == np.uint8
    assert fr.max() > 80 and (fr == 0).mean() > 0.5  # the links bright on an empty background
    s = tiny.states[0, :3].copy()
    moved = s.copy()
    moved[:, 2:] += 3.0  # other velocities, the same angles: the same picture
    assert np.array_equal(F.render_states(s, 16), F.render_states(moved, 16))
    other = s.copy()
    other[:, 0] += 1.0
    assert not np.array_equal(F.render_states(s, 16), F.render_states(other, 16))
    assert np.array_equal(tiny.terminated, acrobot.is_terminal(tiny.states))


def test_frames_file_round_trips_byte_identically_and_workers_change_nothing(tiny, tmp_path):
    a, b = tmp_path / "a.parquet", tmp_path / "b.parquet"
    F.write_frames(tiny, a)
    again = F.frame_episodes(tiny.states, tiny.actions, tiny.episodes, 16, workers=2)  # spawned workers, fixed chunks
    F.write_frames(again, b)
    assert a.read_bytes() == b.read_bytes()
    back = F.read_frames(a)
    for name in ("frames", "states", "actions", "terminated", "episodes"):
        assert np.array_equal(getattr(back, name), getattr(tiny, name)), name


def test_bad_frame_files_are_errors_naming_the_file_and_the_problem(tiny, tmp_path):
    good = tmp_path / "frames.parquet"
    F.write_frames(tiny, good)
    with pytest.raises(DataError, match="not found"):
        F.read_frames(tmp_path / "none.parquet")
    cut = tmp_path / "cut.parquet"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(DataError, match=r"cut\.parquet: not a readable Parquet"):
        F.read_frames(cut)
    table = pq.read_table(good)
    short = tmp_path / "short.parquet"
    pq.write_table(table.slice(0, table.num_rows - 3), short)  # the last episode lost its last steps
    with pytest.raises(DataError, match="different lengths"):
        F.read_frames(short)
    wrong = tmp_path / "wrong.parquet"
    pq.write_table(table.replace_schema_metadata({b"nodempc.frame_size": b"32"}), wrong)  # 16x16 bytes said to be 32x32
    with pytest.raises(DataError, match=r"column 'frame' has type fixed_size_binary\[256\]"):
        F.read_frames(wrong)
    with pytest.raises(ValueError, match="frame size 20"):
        F.render_states(tiny.states[0, :1], 20)


def test_autoencoder_learns_the_frames_and_its_latents_carry_the_angles():
    s, a = _episodes(40, 20, 1)
    data = F.frame_episodes(s, a, range(40), 16)
    flat, angles = data.frames.reshape(-1, 16, 16), data.states[..., :2].reshape(-1, 2)
    gen = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    ae = ConvAutoencoder(16, latent=8, channels=(8, 16))
    base = float(((to_input(flat[700:]) - to_input(flat[:700]).mean(0)) ** 2).mean())  # the mean frame's error
    result = train_autoencoder(ae, flat[:700], flat[700:], AutoencoderConfig(iterations=600, batch=32, lr=3e-3, eval_every=200), gen)
    assert result.best_val_loss < 0.6 * base
    codec = LatentCodec.fit(ae, flat[:700])
    z = codec.encode_frames(data.frames)
    assert z.shape == (40, 21, 8) and abs(float(z.reshape(-1, 8)[:700].mean())) < 1e-4
    assert codec.decode(torch.as_tensor(z[:2, :3])).shape == (2, 3, 16, 16)
    probe = AngleProbe(8, (32,))
    train_probe(probe, z.reshape(-1, 8)[:700], angles[:700], HeadConfig(iterations=300, batch=64), gen)
    with torch.no_grad():
        err = np.abs(acrobot.wrap_angle(probe.angles(torch.as_tensor(z.reshape(-1, 8)[700:])).numpy() - angles[700:]))
    assert np.median(err) < 0.5  # far better than chance (pi / 2), from 16x16 frames after a few seconds
    head = TerminationHead(8, (16,))
    fig = train_termination(head, z.reshape(-1, 8), data.terminated.ravel(), HeadConfig(iterations=50, batch=64), gen)
    assert 0 < fig["positive_fraction"] < 1
    with pytest.raises(ValueError, match="no frame of the training data is terminated"):
        train_termination(head, z.reshape(-1, 8), np.zeros(z.shape[0] * z.shape[1], bool), HeadConfig(iterations=1), gen)
    seq = sequence_model("latent_ode", 8, context=4, latent=8, hidden=16, field=(16,), decoder=(16,))
    assert torch.equal(seq.scale, torch.ones(8))


def test_latent_value_data_pairs_consecutive_frames_and_drops_steps_past_the_line():
    from nodempc.pixels.control import latent_transitions

    z = np.arange(2 * 5 * 3, dtype=np.float32).reshape(2, 5, 3)  # (E, T + 1, d)
    actions = np.array([[0, 1, 2, 0], [2, 2, 1, 0]])
    term = np.zeros((2, 5), bool)
    term[1, 2] = True  # episode 1 is above the line at step 2: no transition starts there
    tr = latent_transitions(z, actions, term)
    assert tr.states.shape == (2 * 3 - 1, 6) and tr.mask.sum(1).eq(1).all()
    first = tr.states[0]
    assert torch.equal(first, torch.as_tensor(np.concatenate([z[0, 0], z[0, 1]])))  # the state at t = 1: (z_0, z_1)
    assert torch.equal(tr.successors[0, actions[0, 1]], torch.as_tensor(np.concatenate([z[0, 1], z[0, 2]])))


def test_control_from_frames_hands_the_planner_encoded_frames_only_and_times_the_render_apart():
    from nodempc.models.value import QNetwork, ValueFunction
    from nodempc.pixels.control import FrameObserved, PixelMPC, planner_ms, privileged, steps_to_go
    from nodempc.planning.episodes import run_episodes
    from nodempc.planning.optimizers import CEM

    torch.manual_seed(0)
    ae = ConvAutoencoder(16, latent=4, channels=(8, 16))
    codec = LatentCodec(ae, torch.zeros(4), torch.ones(4))
    model = sequence_model("gru", 4, context=3, hidden_size=8, head=(8,))
    head, probe = TerminationHead(4, (8,)), AngleProbe(4, (8,))
    value = ValueFunction(QNetwork("raw", 8, hidden=(8,)))
    seen = []

    class Spy(PixelMPC):
        def act(self, observations, idx=None):
            seen.append(np.asarray(observations))
            return super().act(observations, idx)

    for cost in (steps_to_go(head, value), privileged(probe, 40.0)):
        mpc = Spy(model, cost, CEM(8, 1, 0.25, 0.5, 0.02), 3)
        ctl = FrameObserved(mpc, codec)
        eps = run_episodes(ctl, [0, 1], max_steps=4)
        assert [e.steps for e in eps] == [4, 4] and len(ctl.frames[0]) == 4 and ctl.frames[0][0].shape == (16, 16)
        assert len(mpc.beliefs[1]) == 4 and mpc.beliefs[1][0].shape == (4,)
        ms = planner_ms(eps, ctl.render_seconds)
        assert ms["render_ms_per_call"] > 0 and 0 < ms["ms_per_action"] < 1000 * max(max(e.seconds_per_action) for e in eps)
    assert all(o.shape[-1] == 4 for o in seen)  # latents of frames: no state, angle or velocity reaches the planner


def test_study_settings_are_checked_by_name(tmp_path):
    from nodempc.studies.pixels import load_config

    bad = tmp_path / "studies.yaml"
    for spec, match in (({"sizes": 48}, "unknown keys"), ({"size": 50}, r"pixels\.study\.size"), ({"models": ["node"]}, "unknown model"),
                        ({"channels": [8, 16, 32, 64, 128]}, r"pixels\.study\.channels"), ({"episodes": 0}, r"pixels\.study\.episodes")):
        bad.write_text(yaml.safe_dump({"pixels": {"study": spec}}))
        with pytest.raises(SystemExit, match=match):
            load_config(bad)
    assert load_config(tmp_path / "none.yaml").size == 48


def test_frames_stage_settings_come_from_the_studies_file_each_named_when_wrong(tmp_path):
    path = tmp_path / "studies.yaml"
    for spec, match in (({"size": 48, "train_episodes": 4}, r"must set \['test_episodes'\]"),
                        ({"size": 20, "train_episodes": 4, "test_episodes": 1}, r"pixels\.study\.size: 20 px"),
                        ({"size": 16, "train_episodes": 0, "test_episodes": 1}, r"pixels\.study\.train_episodes")):
        path.write_text(yaml.safe_dump({"pixels": {"study": spec}}))
        with pytest.raises(DataError, match=match):
            F.read_spec(path)
    path.write_text(yaml.safe_dump({"pixels": {"study": {"size": 16, "train_episodes": 4, "test_episodes": 1, "seeds": 3}}}))
    assert F.read_spec(path) == F.FrameSpec(16, 4, 1)


def test_split_episodes_picks_full_length_episodes_evenly_spaced_with_their_last_state():
    import pyarrow as pa

    from nodempc.data.table import NEXT_COLUMNS, STATE_COLUMNS

    s, a = _episodes(6, 3, 2)
    ids = np.array([10, 13, 17, 21, 22, 30])
    s[2, 3:], a[2, 2:] = np.nan, 0  # the third episode (id 17) is cut short after 2 steps: left out
    rows = [(e, t) for e in range(6) for t in range(2 if e == 2 else 3)][::-1]  # any row order
    cols = {"episode": [int(ids[e]) for e, _ in rows], "t": [t for _, t in rows], "action": [int(a[e, t]) for e, t in rows]}
    for k, c in enumerate(STATE_COLUMNS):
        cols[c] = [s[e, t, k] for e, t in rows]
    for k, c in enumerate(NEXT_COLUMNS):
        cols[c] = [s[e, t + 1, k] for e, t in rows]
    states, actions, got = F.split_episodes(pa.table(cols), 3)
    assert got.tolist() == [10, 21, 30]  # evenly spaced over the five full episodes 10, 13, 21, 22, 30
    assert np.array_equal(states, s[[0, 3, 5]]) and np.array_equal(actions, a[[0, 3, 5]])
    assert F.split_episodes(pa.table(cols), 5)[2].tolist() == [10, 13, 21, 22, 30]
    with pytest.raises(DataError, match="5 full-length episodes, 6 asked for"):
        F.split_episodes(pa.table(cols), 6)


def test_report_section_reads_the_summary_and_says_what_falls_short():
    from nodempc.report.from_pixels import section

    assert section(None, "x") == []
    run = {"success_rate": 0.85, "success_rate_ci95": [0.7, 0.95], "mean_steps": 150.0, "mean_steps_ci95": [120.0, 180.0],
           "ms_per_action": 96.0, "render_ms_per_call": None, "privileged": False, "knows": "reward", "seeds": 3, "episodes": 20}
    vs = {"verdict": "worse", "seed_level": {"mean_diff": 80.0, "ci95": [20.0, 140.0]}}
    gru = {**run, "success_rate": 0.5, "success_rate_ci95": [0.3, 0.7], "paired_vs_latent_ode": vs}
    pred = {"valid_horizon_s": 2.0, "valid_horizon_s_per_seed": [1.8, 2.2], "angle_error_rad": {"step0": 0.01, "step5": 0.1}}
    summary = {"latent_ode": run, "gru": gru, "jobs": 2,
               "prediction": {"latent_ode": {**pred, "paired_vs": {"gru": {"verdict": "better", "seed_level": {"mean_diff": 3.0, "ci95": None}}}},
                              "gru": {**pred, "valid_horizon_s": 1.4}},
               "frames": {"size": 48, "train": 40400, "test": 10100, "train_episodes": 400, "terminal_episodes": {"train": 95},
                          "ms_per_frame": None, "by_start": {"episodes_reset": 200, "terminal_episodes_reset": 0, "episodes_energy_bounded": 200,
                                                              "terminal_episodes_energy_bounded": 95}},
               "targets": {"swing_up_from_pixels": {"model": "latent_ode", "success_rate": 0.85, "met": False, "knows": "reward"},
                           "whole_study": {"seconds": 5400.0, "limit_seconds": 7200, "met": True, "jobs": 2, "render_workers": 2}},
               "seconds": {"render": 70.0, "control": None, "total": 5330.0}}
    latency = {"alone": {"latent_ode": {"ms_per_action": 55.0, "render_ms_per_call": 3.5}}, "threads": 1, "episode_seeds": [5000]}
    text = "\n".join(section(summary, "../presets/results", latency, "../benchmarks"))
    assert "latent ODE 85% (**not met**, 5% short)" in text and "<= 2.00 h (2 worker processes" in text and ": 1.50 h (**met**)" in text
    assert "| latent ODE | reward | no | 85% [70%, 95%] | 150.0 [120.0, 180.0] | 55 | 3.5 | 96 | 3 x 20 | reference |" in text
    assert "| GRU | reward | no | 50% [30%, 70%] | 150.0 [120.0, 180.0] | - | - | 96 | 3 x 20 |" in text  # not measured alone
    assert "| GRU | reward | no | 50% [30%, 70%] |" in text and "worse: +80.0 steps [+20.0, +140.0]" in text
    assert "| GRU | 1.4 s (1.8-2.2) | 0.010 | 0.100 | better: +3.0 steps |" in text  # the latent ODE's horizon minus the GRU's
    assert "95 of the 200 from `energy_bounded` starts, 0 of the 200 from `reset` starts" in text and "- ms a frame" in text
    assert "no provenance" in text  # a summary without its provenance reads as stale
    horizon = {"gru": {"reset": {"valid_horizon": 100.0}, "energy_bounded": {"valid_horizon": 29.0}},
               "node": {"reset": {"valid_horizon": 100.0}, "energy_bounded": {"valid_horizon": 36.0}}}
    observe = {"angles": {"latent_ode": {"valid_horizon_s": 2.5}}}
    text = "\n".join(section(summary, "x", horizon=horizon, observe=observe, dt=0.2, cap_steps=100))
    assert "reach 20.0 s from `reset` starts and 5.8-7.2 s from `energy_bounded` starts" in text and "latent ODE 2.5 s" in text
    by_start = {"cap_s": 12.0, "by_start": {"energy_bounded": {
        "latent_ode": {"valid_horizon_s": 0.2, "censored": 0.0, "paired_vs": {"gru": {"verdict": "no detectable difference",
                                                                                     "seed_level": {"mean_diff": -0.5, "ci95": [-1.0, 0.1]}}}},
        "gru": {"valid_horizon_s": 0.28, "censored": 0.0}}}}
    text = "\n".join(section(summary, "x", horizon=horizon, dt=0.2, by_start=by_start))
    assert "| `energy_bounded` | 0.20 s | 0.28 s | - | no detectable difference: -0.5 steps [-1.0, +0.1] | - | 5.8-7.2 s |" in text


def test_each_model_is_compared_with_the_latent_ode_over_model_seeds_on_the_same_episodes():
    from nodempc.studies.pixels import vs_latent_ode

    rng = np.random.default_rng(0)
    base = rng.integers(80, 200, 12).astype(float)
    family = {"latent_ode": {"outcomes": {"steps": [base + rng.normal(0, 3, 12) for _ in range(3)]}},
              "gru": {"outcomes": {"steps": [base + 60 + rng.normal(0, 3, 12) for _ in range(3)]}},
              "mlp_stack": {"outcomes": {"steps": [base + rng.normal(0, 3, 12) for _ in range(2)]}}}
    vs_latent_ode(family, {"equivalence_margin": 0.2, "alpha": 0.05, "bootstrap": 200})
    assert "paired_vs_latent_ode" not in family["latent_ode"]
    gru, mlp = family["gru"]["paired_vs_latent_ode"], family["mlp_stack"]["paired_vs_latent_ode"]
    assert 50 < gru["seed_level"]["mean_diff"] < 70 and gru["verdict"] == "worse"  # its steps minus the latent ODE's
    assert gru["seed_level"]["n"] == 3 and mlp["seed_level"]["n"] == 2 and gru["family"] == mlp["family"] == 2
    assert mlp["verdict"] in ("equivalent", "no detectable difference")


def test_the_frames_model_predicts_frames_from_frames_and_names_a_bad_query(tiny):
    import pandas as pd

    from nodempc.studies.pixels_pyfunc import example, predict_frames

    torch.manual_seed(0)
    codec = LatentCodec(ConvAutoencoder(16, latent=4, channels=(8, 16)), torch.zeros(4), torch.ones(4))
    model = sequence_model("latent_ode", 4, context=3, latent=4, hidden=8, field=(8,), decoder=(8,)).eval()
    hist = tiny.frames[0, :5].reshape(5, -1).tolist()
    query = pd.DataFrame({"frames": [hist, hist], "actions": [tiny.actions[0, :4].tolist()] * 2, "future_actions": [[0, 1, 2], [2, 2, 2]]})
    out = predict_frames(codec, model, query)
    assert len(out) == 2 and len(out["frames"][0]) == 3 and len(out["frames"][0][0]) == 256
    assert max(max(f) for f in out["frames"][0]) <= 255
    assert len(predict_frames(codec, model, example(16))) == 1
    for bad, match in ((query.drop(columns="future_actions"), "missing column"), (query.assign(actions=[[0, 1]] * 2), "need 4 actions"),
                       (query.assign(future_actions=[[0, 5, 1]] * 2), "actions must be integers"),
                       (query.assign(frames=[[f[:100] for f in hist]] * 2), "256 values")):
        with pytest.raises(ValueError, match=match):
            predict_frames(codec, model, bad)
