"""The DAPG converter: an mjrl-layout pickle converts to the same forward pass; hostile or broken
pickles are refused with one line and their code never runs; the expert drives a real Adroit env.

The pickles here are written by stand-in classes registered under mjrl's module names, holding
real torch ``Linear`` layers, so their layout is what ``pickle.dump(mjrl_policy)`` writes with
today's torch. ``FGO_DAPG_PICKLES=<folder with hammer-v0.pickle ...>`` also converts the user's
own hand_dapg pickles (never shipped with the project).
"""

from __future__ import annotations

import os
import pickle
import sys
import types
from pathlib import Path

import numpy as np
import pytest
import torch

from fgo_studio.cli import main as cli_main
from fgo_studio.errors import ConfigError
from fgo_studio.sim.experts import dapg, dapg_pickle
from fgo_studio.sim.experts.dapg import DapgImportError, DapgPolicy, convert_dapg_bytes


class FCNetwork(torch.nn.Module):
    """mjrl.utils.fc_network.FCNetwork's attributes (obs → hidden → act, tanh, shift/scale)."""

    def __init__(self, sizes, in_shift=None, in_scale=None, out_shift=None, out_scale=None):
        super().__init__()
        self.obs_dim, self.act_dim = sizes[0], sizes[-1]
        self.layer_sizes = tuple(sizes)
        self.transformations = dict(in_shift=in_shift, in_scale=in_scale, out_shift=out_shift, out_scale=out_scale)
        self.in_shift = torch.from_numpy(np.float32(in_shift)) if in_shift is not None else torch.zeros(self.obs_dim)
        self.in_scale = torch.from_numpy(np.float32(in_scale)) if in_scale is not None else torch.ones(self.obs_dim)
        self.out_shift = torch.from_numpy(np.float32(out_shift)) if out_shift is not None else torch.zeros(self.act_dim)
        self.out_scale = torch.from_numpy(np.float32(out_scale)) if out_scale is not None else torch.ones(self.act_dim)
        self.fc_layers = torch.nn.ModuleList([torch.nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:])])
        self.nonlinearity = torch.tanh

    def forward(self, x):
        out = (x - self.in_shift) / (self.in_scale + 1e-8)
        for layer in self.fc_layers[:-1]:
            out = self.nonlinearity(layer(out))
        return self.fc_layers[-1](out) * self.out_scale + self.out_shift


class MLP:
    """mjrl.policies.gaussian_mlp.MLP's attributes."""

    def __init__(self, sizes, rng, transforms=True):
        n, m = sizes[0], sizes[-1]
        kw = {}
        if transforms:
            kw = dict(in_shift=rng.normal(size=n), in_scale=rng.uniform(0.1, 2.0, n),
                      out_shift=rng.normal(size=m), out_scale=rng.uniform(0.1, 1.0, m))
        self.n, self.m, self.min_log_std = n, m, -3
        self.model = FCNetwork(sizes, **kw)
        self.log_std = torch.full((m,), -1.5, requires_grad=True)
        self.log_std_val = np.float64(self.log_std.data.numpy().ravel())
        self.param_shapes = [tuple(p.shape) for p in self.model.parameters()]
        self.obs_var = torch.randn(n)


@pytest.fixture
def mjrl_modules(monkeypatch):
    """Register the stand-ins as mjrl.utils.fc_network.FCNetwork and mjrl.policies.gaussian_mlp.MLP."""
    names = {"mjrl.utils.fc_network": ("FCNetwork", FCNetwork), "mjrl.policies.gaussian_mlp": ("MLP", MLP)}
    for pkg in ("mjrl", "mjrl.utils", "mjrl.policies"):
        monkeypatch.setitem(sys.modules, pkg, types.ModuleType(pkg))
    for mod, (attr, cls) in names.items():
        m = types.ModuleType(mod)
        setattr(m, attr, cls)
        monkeypatch.setitem(sys.modules, mod, m)
        monkeypatch.setattr(cls, "__module__", mod)
    yield


def _policy_pickle(sizes=(46, 8, 8, 26), seed=0, protocol=3, transforms=True) -> tuple[bytes, MLP]:
    torch.manual_seed(seed)
    pol = MLP(sizes, np.random.default_rng(seed), transforms)
    return pickle.dumps(pol, protocol=protocol), pol


@pytest.mark.parametrize("protocol,transforms", [(3, True), (2, True), (4, False)])
def test_conversion_gives_the_same_forward_pass(mjrl_modules, tmp_path, protocol, transforms):
    data, pol = _policy_pickle(protocol=protocol, transforms=transforms)
    w = convert_dapg_bytes(data)
    assert w.layer_sizes == (46, 8, 8, 26) and w.nonlinearity == "tanh"
    np.testing.assert_array_equal(w.weights[1], pol.model.fc_layers[1].weight.detach().numpy())
    np.testing.assert_array_equal(w.log_std, np.full(26, -1.5, np.float32))
    obs = np.random.default_rng(1).normal(size=(5, 46))
    with torch.no_grad():
        ref = pol.model(torch.from_numpy(obs.astype(np.float32))).numpy()
    got = DapgPolicy(w)(obs)
    assert got.shape == (5, 26)
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-4)
    assert np.abs(ref).max() > 0.5  # the shift/scale matter: a wrong transform would not pass
    # the .npz written by the CLI gives the same actions, and holds no pickled objects
    pkl, out = tmp_path / "hammer-v0.pickle", tmp_path / "hammer.npz"
    pkl.write_bytes(data)
    assert cli_main(["experts", "import-dapg", str(pkl), "--out", str(out), "--task", "adroit_hammer"]) == 0
    np.testing.assert_allclose(DapgPolicy.from_npz(out)(obs), got, rtol=1e-12, atol=1e-12)
    with np.load(out, allow_pickle=False) as z:
        assert str(z["format"]) == dapg.FORMAT and z["weight_0"].shape == (8, 46)


class _System:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


class _Eval:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (eval, (f"open({str(self.marker)!r}, 'w')",))


@pytest.mark.parametrize("evil", [_System, _Eval])
def test_malicious_pickle_is_refused_and_never_runs(mjrl_modules, tmp_path, capsys, evil):
    marker = tmp_path / "pwned"
    _, pol = _policy_pickle()
    pol.payload = evil(marker)  # hidden inside an otherwise valid policy
    for data in (pickle.dumps(evil(marker), protocol=3), pickle.dumps(pol, protocol=3)):
        with pytest.raises(DapgImportError, match=r"refused \(nothing was run\)") as e:
            convert_dapg_bytes(data)
        assert "\n" not in str(e.value) and ("system" in str(e.value) or "eval" in str(e.value))
    pkl = tmp_path / "evil.pickle"
    pkl.write_bytes(pickle.dumps(pol, protocol=3))
    assert cli_main(["experts", "import-dapg", str(pkl), "--out", str(tmp_path / "x.npz")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "not part of an mjrl DAPG policy" in err
    assert not marker.exists() and not (tmp_path / "x.npz").exists()


def test_whitelisted_names_cannot_be_turned_into_calls(tmp_path):
    # getattr is accepted only for torch.tanh/relu on the torch namespace
    data = b"\x80\x03cbuiltins\ngetattr\nctorch._C\n_VariableFunctions\nX\x04\x00\x00\x00evalq\x00\x86R."
    with pytest.raises(DapgImportError, match="getattr"):
        convert_dapg_bytes(data)
    # numpy arrays of Python objects (dtype 'O') are refused
    data = b"\x80\x03cnumpy\ndtype\nX\x02\x00\x00\x00O8K\x00K\x01\x87R."
    with pytest.raises(DapgImportError, match="plain numeric dtypes"):
        convert_dapg_bytes(data)
    # BUILD cannot set attributes of a whitelisted class (here: numpy.dtype's __init__ := set)
    data = b"\x80\x03cnumpy\ndtype\nN}X\x08\x00\x00\x00__init__cbuiltins\nset\ns\x86b."
    with pytest.raises(DapgImportError, match="sets the state"):
        convert_dapg_bytes(data)
    assert dapg_pickle._Dtype.__init__ is not set
    # persistent ids (torch.save's own pickles) are refused
    with pytest.raises(DapgImportError, match="persistent ids"):
        convert_dapg_bytes(b"\x80\x03X\x01\x00\x00\x00aQ.")
    # a pickle of a plain dict is not a policy
    with pytest.raises(DapgImportError, match="not an mjrl.policies.gaussian_mlp.MLP"):
        convert_dapg_bytes(pickle.dumps({"a": 1}))


def test_truncated_or_foreign_file_gives_a_clear_error(mjrl_modules, tmp_path):
    data, _ = _policy_pickle()
    for cut, what in ((data[: len(data) // 2], "truncated"), (b"", "truncated"), (b"hello, not a pickle", "pickle")):
        p = tmp_path / "broken.pickle"
        p.write_bytes(cut)
        with pytest.raises(DapgImportError, match=what) as e:
            dapg.read_dapg_pickle(p)
        assert "\n" not in str(e.value) and "broken.pickle" in str(e.value)
    with pytest.raises(DapgImportError, match="not a file"):
        dapg.read_dapg_pickle(tmp_path / "missing.pickle")
    with pytest.raises(DapgImportError, match="not a converted DAPG policy"):
        np.savez(tmp_path / "other.npz", a=np.zeros(3))
        DapgPolicy.from_npz(tmp_path / "other.npz")


def test_expert_drives_a_real_adroit_env(mjrl_modules, tmp_path):
    gym = pytest.importorskip("gymnasium")
    gr = pytest.importorskip("gymnasium_robotics")
    gym.register_envs(gr)
    for task, t in dapg.DAPG_TASKS.items():  # the v0 policy sizes are the v1 spaces
        env = gym.make(t["gym_id"])
        assert (env.observation_space.shape, env.action_space.shape) == ((t["obs_dim"],), (t["act_dim"],)), task
        env.close()
    data, pol = _policy_pickle(sizes=(46, 8, 26))
    out = tmp_path / "hammer.npz"
    dapg.save_npz(convert_dapg_bytes(data), out)
    with pytest.raises(ConfigError, match="adroit_door has 39 and 28"):
        dapg.parse_expert(f"dapg:{out}", "adroit_door")
    with pytest.raises(ConfigError, match="dapg:PATH.npz"):
        dapg.parse_expert(str(out), "adroit_hammer")
    rc = cli_main(["generate", "--task", "adroit_door", "--expert", f"dapg:{out}", "--episodes", "1",
                   "--out", str(tmp_path / "door.zarr"), "--obs", "lowdim", "--no-progress"])
    assert rc == 2 and not (tmp_path / "door.zarr").exists()  # refused before any env or file is made
    expert = dapg.parse_expert(f"dapg:{out}", "adroit_hammer")
    env = gym.make("AdroitHandHammer-v1")
    obs, _ = env.reset(seed=0)
    expert.reset(env, np.random.default_rng(0))
    for _ in range(3):
        a = expert.act(env)
        with torch.no_grad():
            ref = pol.model(torch.from_numpy(obs.astype(np.float32))).numpy()
        np.testing.assert_allclose(a, np.clip(ref, -1, 1), atol=1e-4)
        obs, *_ = env.step(a)
    env.close()
    assert not expert.done
    # through the project's Adroit env (what `generate --expert dapg:...` drives): the same first action
    adroit = pytest.importorskip("fgo_studio.sim.envs.adroit")
    with adroit.make_adroit_env("adroit_hammer", obs_mode="lowdim", seed=0) as penv:
        expert.reset(penv)
        gym_env = gym.make("AdroitHandHammer-v1")
        gym_obs, _ = gym_env.reset(seed=0)
        gym_env.close()
        np.testing.assert_allclose(expert.act(penv), np.clip(expert.policy(gym_obs), -1, 1), atol=1e-9)


@pytest.mark.skipif(not os.environ.get("FGO_DAPG_PICKLES"), reason="set FGO_DAPG_PICKLES to a folder with hand_dapg's policies")
@pytest.mark.parametrize("name,sizes", [("hammer", (46, 32, 32, 26)), ("door", (39, 32, 32, 28)), ("pen", (45, 64, 64, 24))])
def test_users_hand_dapg_pickles(name, sizes):
    p = Path(os.environ["FGO_DAPG_PICKLES"]) / f"{name}-v0.pickle"
    if not p.exists():
        pytest.skip(f"{p} not found")
    w = dapg.read_dapg_pickle(p)
    assert w.layer_sizes == sizes and w.nonlinearity == "tanh"
