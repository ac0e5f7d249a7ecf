"""t-SNE analysis: embedding, separation scores, files, and the zero-shot feature collection loop."""
from pathlib import Path

import numpy as np
import pytest

# the analysis extra (pandas, rliable) is optional on a bare GPU node (setup.sh --offline): skip there
pd = pytest.importorskip("pandas")
import torch

from dreamer_peac.analysis import tsne as T


def clusters(n_per=60, n_classes=3, dim=20, sep=10.0, seed=0):
    rng = np.random.default_rng(seed)
    centers = rng.normal(0, sep, size=(n_classes, dim))
    x = np.concatenate([c + rng.normal(0, 1, size=(n_per, dim)) for c in centers])
    y = np.repeat(np.arange(n_classes), n_per)
    return x.astype(np.float32), y


def test_scores_on_2d_points():
    rng = np.random.default_rng(1)
    sep, y = clusters(n_per=100, dim=2, sep=20.0)
    assert T.knn_accuracy(sep, y, k=5) > 0.97
    assert T.silhouette(sep, y) > 0.7
    mixed = rng.normal(size=(300, 2))
    labels = rng.integers(0, 3, size=300)
    acc = T.knn_accuracy(mixed, labels, k=5)
    assert abs(acc - 1 / 3) < 0.12
    assert abs(T.silhouette(mixed, labels)) < 0.1
    assert np.isnan(T.silhouette(mixed, np.zeros(300, dtype=int)))
    # leave-one-out: a duplicated point does not vote for itself
    assert T.knn_accuracy(np.array([[0.0, 0.0], [0.0, 0.0], [5.0, 5.0]]), [0, 0, 1], k=1) == pytest.approx(2 / 3)


def test_tsne_from_features_writes_files_and_separates(tmp_path):
    x, y = clusters(n_per=40)
    names = {0: "mass0.4", 1: "mass1.0", 2: "mass1.6"}
    meta = {"episode": np.tile(np.arange(2), 60), "step": np.arange(120)}
    res = T.tsne_from_features(x, y, names, meta, tmp_path / "sep", title="separated", perplexity=20,
                               max_iter=250, threads=1, log=lambda s: None)
    assert Path(res["png"]).stat().st_size > 0 and Path(res["json"]).is_file()
    df = pd.read_csv(res["csv"])
    assert list(df.columns) == ["x", "y", "embodiment_id", "embodiment_name", "episode", "step"]
    assert len(df) == len(x)
    np.testing.assert_array_equal(df["embodiment_id"].to_numpy(), y)
    assert list(df["embodiment_name"][:1]) == ["mass0.4"] and df["embodiment_name"].iloc[-1] == "mass1.6"
    np.testing.assert_array_equal(df["step"].to_numpy(), np.arange(120))
    assert res["knn_accuracy"] > 0.95 and res["n_points"] == 120 and res["n_embodiments"] == 3

    # the same points with labels that carry no information: near chance
    rng = np.random.default_rng(0)
    one_cloud = rng.normal(size=(120, 20)).astype(np.float32)
    res = T.tsne_from_features(one_cloud, rng.permutation(y), names, None, tmp_path / "mixed", perplexity=20,
                               max_iter=250, threads=1, log=lambda s: None)
    assert abs(res["knn_accuracy"] - res["chance"]) < 0.15
    assert res["silhouette"] < 0.1


# ---- Fakes for the interface only (agent.policy / agent.observe and a gymnasium-like env). They stand in
# ---- for the real Agent and envs.make_env, which collect_features talks to; they are not under test.
class FakeEnv:
    """Episodes of `length` steps; the image is filled with the embodiment id (so features differ)."""

    def __init__(self, eid, length=7):
        self.eid, self.length, self.t, self.closed = eid, length, 0, False

    def _obs(self):
        return {"image": np.full((3, 8, 8), 10 * self.eid + self.t, dtype=np.uint8),
                "embodiment_id": np.int64(self.eid)}

    def reset(self, seed=None):
        self.t = 0
        return self._obs(), {"embodiment_id": self.eid, "embodiment_name": f"emb{self.eid}"}

    def step(self, action):
        assert action.shape == (2,) and action.dtype == np.float32
        self.t += 1
        return self._obs(), 0.0, False, self.t >= self.length, {}

    def close(self):
        self.closed = True


class FakeAgent:
    def __init__(self):
        self.policy_calls, self.batches = [], []

    def policy(self, obs, state, mode="explore"):
        assert mode == "eval"
        assert obs["image"].dtype == torch.uint8 and obs["image"].shape == (1, 3, 8, 8)
        self.policy_calls.append((bool(obs["is_first"][0]), state))
        step = 0 if state is None else state + 1
        return {"action": torch.full((1, 2), 0.5)}, step

    def observe(self, batch):
        self.batches.append(batch)
        img = batch["image"].float().mean(dim=(2, 3, 4))            # (1, T)
        deter = torch.stack([img, img * 0 + 1], -1)                  # (1, T, 2)
        feat = torch.cat([deter, batch["action"]], -1)               # (1, T, 4)
        return {"feat": feat, "deter": deter}


def test_collect_features_with_fake_agent_and_env():
    agent, envs = FakeAgent(), []

    def make_env(eid, seed):
        envs.append(FakeEnv(eid))
        return envs[-1]

    feats, labels, meta = T.collect_features(agent, make_env, [3, 5], episodes=2, max_steps=None, device="cpu")
    assert feats.shape == (2 * 2 * 7, 4) and labels.tolist() == [3] * 14 + [5] * 14
    assert meta["episode"].tolist() == ([0] * 7 + [1] * 7) * 2 and meta["step"].tolist() == list(range(7)) * 4
    assert meta["names"] == {3: "emb3", 5: "emb5"} and all(e.closed for e in envs)
    # is_first only at the first step of each episode; the policy state is carried within an episode
    assert [c[0] for c in agent.policy_calls[:8]] == [True] + [False] * 6 + [True]
    assert agent.policy_calls[0][1] is None and agent.policy_calls[7][1] is None
    b = agent.batches[0]
    assert b["image"].shape == (1, 7, 3, 8, 8) and b["image"].dtype == torch.uint8
    assert b["is_first"].dtype == torch.bool and b["is_first"][0].tolist() == [True] + [False] * 6
    assert b["embodiment_id"].dtype == torch.int64 and b["embodiment_id"].shape == (1, 7)
    assert b["action"].dtype == torch.float32 and b["action"].shape == (1, 7, 2)
    assert b["action"][0, 0].tolist() == [0.0, 0.0] and b["action"][0, 1].tolist() == [0.5, 0.5]
    np.testing.assert_allclose(feats[:7, 0], 30 + np.arange(7))   # from the episode's own images

    d, _, _ = T.collect_features(FakeAgent(), make_env, [3], episodes=1, max_steps=4, deter_only=True)
    assert d.shape == (4, 2)


def test_run_tsne_end_to_end_with_fakes(tmp_path):
    res = T.run_tsne(FakeAgent(), lambda eid, seed: FakeEnv(eid, length=15), [0, 4, 9], tmp_path, episodes=2,
                     perplexity=10, max_iter=250, threads=1, log=lambda s: None)
    df = pd.read_csv(res["csv"])
    assert len(df) == 3 * 2 * 15 and sorted(df["embodiment_id"].unique()) == [0, 4, 9]
    assert set(df["embodiment_name"]) == {"emb0", "emb4", "emb9"}
    assert Path(res["png"]).stat().st_size > 0
    assert res["knn_accuracy"] > 0.9   # the fake's features are disjoint per embodiment


def test_collect_features_with_the_real_agent():
    """The same loop against the real Agent (small preset, CPU) and the fake env: the contract holds."""
    from dreamer_peac.backbones.dreamer.agent import Agent
    from dreamer_peac.config import load_config

    cfg = load_config(["method=peac_lbs", "preset=small", "train.device=cpu", "phase=pretrain"])
    agent = Agent(cfg, {"image": ((3, 64, 64), np.dtype(np.uint8))}, 2, 2, torch.device("cpu"))

    class Env64(FakeEnv):
        def _obs(self):
            return {"image": np.full((3, 64, 64), 40 * self.eid + self.t, dtype=np.uint8),
                    "embodiment_id": np.int64(self.eid)}

    feats, labels, meta = T.collect_features(agent, lambda eid, seed: Env64(eid, length=6), [0, 1], 1, None,
                                             False, "cpu")
    deter, _, _ = T.collect_features(agent, lambda eid, seed: Env64(eid, length=6), [0], 1, 3, True, "cpu")
    assert feats.shape[0] == 12 and labels.tolist() == [0] * 6 + [1] * 6 and np.isfinite(feats).all()
    assert deter.shape[0] == 3 and deter.shape[1] < feats.shape[1]


def test_tsne_snapshot_prints_the_summary_line_and_the_paths(tmp_path, monkeypatch, capsys):
    """`dreamer-peac tsne` ends with the summary line and the written paths; the numbers stay in the JSON
    file, not printed as a Python dict."""
    from types import SimpleNamespace

    from dreamer_peac.analysis import snapshot_eval as SE

    suite = SimpleNamespace(name="fake_suite", embodiment=lambda eid: SimpleNamespace(name=f"emb{eid}"))
    cfg = SimpleNamespace(seed=0, method=SimpleNamespace(name="fake"))
    monkeypatch.setattr(SE, "_open", lambda *a, **k: (FakeAgent(), cfg, suite, lambda eid: FakeEnv(eid, length=15),
                                                      torch.device("cpu"), {}, [0, 4, 9]))
    monkeypatch.setattr(T, "embed", lambda feats, **k: np.asarray(feats, dtype=np.float64)[:, :2]
                        + np.random.default_rng(0).normal(0, 1e-3, (len(feats), 2)))
    res = SE.tsne_snapshot("unused.pt", embodiments="unseen", episodes=2, out_dir=str(tmp_path / "ts"))
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 2, lines
    assert lines[0].startswith("t-SNE: 90 states, 3 embodiments; 5-NN accuracy")
    assert lines[1] == f"wrote {res['png']}, {res['csv']} and {res['json']} (every number above and the settings)"
    assert not any(line.lstrip().startswith("{") or "'knn_accuracy'" in line for line in lines)
    assert Path(res["json"]).is_file()
