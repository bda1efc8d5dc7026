"""The MCTS speed workload and one adapter per library, for ``mcts_speed.py``.

Workload (issue 4): latent size 64; recurrent = dynamics MLP (64 + one-hot A -> 128 -> 64, ReLU then
tanh) and prediction MLP (64 -> 128 -> A logits + value, ReLU); reward 0, discount 0.997; 50
simulations; ``B`` roots with random latent states. Every library gets the same weights (drawn once with
NumPy) and the same root states.

In torch the one-hot half of the first dynamics layer is a row gather (``W_a[a]``), which is the same
product as ``one_hot(a) @ W_a``; recede and LightZero share that one torch model, so their difference
is the tree and its glue. mctx runs the same MLP in JAX (one-hot concatenation, as written), compiled
with the whole search by XLA.

Every adapter is ``make_*(workload, B, policy) -> search()``, a callable running one search over the
``B`` roots and returning the chosen actions (as a NumPy array) after the work is finished.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

D, H, SIMS, GAMMA = 64, 128, 50, 0.997

NOTES = {
    "recede": "recede.planners.mcts: tree statistics in preallocated [B, M, A] arrays, walked by numba "
              "(one compiled call per simulation for all B roots; Gumbel: one model call per sequential-halving "
              "round, batched_rounds=True); pUCT = MuZeroSearch defaults (MuZero "
              "min-max Q over the tree, Dirichlet 0.25/0.3, temperature 1); Gumbel = GumbelMuZeroSearch "
              "defaults (16 considered actions, sigma 50/0.1).",
    "mctx": "mctx muzero_policy / gumbel_muzero_policy with their defaults, model and search jitted together "
            "(jax CPU); timed after compiling, compile time reported beside.",
    "lightzero": "LightZero 0.2.0 MuZeroMCTSCtree (C++ tree, Python loop over simulations), roots prepared "
                 "with Dirichlet noise as its collector does; its default inverse value transform h^-1 is "
                 "replaced by the identity (the workload's values are raw), which only saves it time.",
}


@dataclass(frozen=True)
class Workload:
    A: int
    weights: dict  # name -> float32 array
    roots: np.ndarray  # [Bmax, D] float32

    @staticmethod
    def make(A: int, b_max: int = 256, seed: int = 0) -> Workload:
        rng = np.random.default_rng(seed + A)

        def lin(i, o):
            return (rng.normal(size=(i, o)) / np.sqrt(i)).astype(np.float32), np.zeros(o, dtype=np.float32)

        w = {}
        w["Wd1"], w["bd1"] = lin(D + A, H)
        w["Wd2"], w["bd2"] = lin(H, D)
        w["Wp1"], w["bp1"] = lin(D, H)
        w["Wp2"], w["bp2"] = lin(H, A + 1)
        w["bp2"] = rng.normal(scale=0.5, size=A + 1).astype(np.float32)  # a non-flat prior
        roots = np.tanh(rng.normal(size=(b_max, D))).astype(np.float32)
        return Workload(A=A, weights=w, roots=roots)


# ----------------------------------------------------------------------------------------- torch model
class TorchModel:
    """The workload's recurrent function in torch (shared by recede and LightZero)."""

    def __init__(self, wl: Workload, B: int):
        import torch

        t = {k: torch.from_numpy(v.copy()) for k, v in wl.weights.items()}
        self.A = wl.A
        self.Ws, self.Wa = t["Wd1"][:D].contiguous(), t["Wd1"][D:].contiguous()
        self.bd1, self.Wd2, self.bd2 = t["bd1"], t["Wd2"], t["bd2"]
        self.Wp1, self.bp1, self.Wp2, self.bp2 = t["Wp1"], t["bp1"], t["Wp2"], t["bp2"]
        self._consts = {}  # batch size -> (reward, discount): one allocation per size, as a real model's buffers
        self.roots = torch.from_numpy(wl.roots[:B].copy())

    def predict(self, h):
        import torch

        o = torch.addmm(self.bp2, torch.addmm(self.bp1, h, self.Wp1).relu_(), self.Wp2)
        return o[:, : self.A], o[:, self.A]

    def dynamics(self, s, a):
        import torch

        h = torch.addmm(self.bd1, s, self.Ws)
        h += self.Wa.index_select(0, a)
        return torch.addmm(self.bd2, h.relu_(), self.Wd2).tanh_()

    def recurrent(self, s, a):
        ns = self.dynamics(s, a)
        logits, value = self.predict(ns)
        n = s.shape[0]
        consts = self._consts.get(n)
        if consts is None:
            import torch

            consts = self._consts[n] = (torch.zeros(n), torch.full((n,), GAMMA))
        return consts[0], consts[1], logits, value, ns


# ----------------------------------------------------------------------------------------- recede
def make_recede(wl: Workload, B: int, policy: str, *, deterministic: bool = False, seed: int = 0,
                batched_rounds: bool = True):
    import torch

    from recede.planners.mcts import GumbelMuZeroSearch, MuZeroSearch

    model = TorchModel(wl, B)
    if policy == "gumbel":
        search = GumbelMuZeroSearch(num_simulations=SIMS, seed=seed, batched_rounds=batched_rounds,
                                    **({"gumbel_scale": 0.0} if deterministic else {}))
    else:
        kw = {"dirichlet_fraction": 0.0, "temperature": 0.0, "q_normalization": "siblings"} if deterministic else {}
        search = MuZeroSearch(num_simulations=SIMS, seed=seed, **kw)

    def run(full: bool = False):
        with torch.no_grad():
            logits, value = model.predict(model.roots)
            r = search(model.recurrent, logits, value, model.roots)
        return r if full else r.action.numpy()

    return run


# ----------------------------------------------------------------------------------------- mctx
def make_mctx(wl: Workload, B: int, policy: str, *, deterministic: bool = False, seed: int = 0):
    import jax
    import jax.numpy as jnp
    import mctx

    A = wl.A
    p = {k: jnp.asarray(v) for k, v in wl.weights.items()}
    roots = jnp.asarray(wl.roots[:B])

    def predict(h):
        o = jax.nn.relu(h @ p["Wp1"] + p["bp1"]) @ p["Wp2"] + p["bp2"]
        return o[:, :A], o[:, A]

    def recurrent_fn(params, rng_key, action, emb):
        x = jnp.concatenate([emb, jax.nn.one_hot(action, A, dtype=emb.dtype)], axis=1)
        ns = jnp.tanh(jax.nn.relu(x @ p["Wd1"] + p["bd1"]) @ p["Wd2"] + p["bd2"])
        logits, value = predict(ns)
        out = mctx.RecurrentFnOutput(reward=jnp.zeros(emb.shape[0]), discount=jnp.full(emb.shape[0], GAMMA),
                                     prior_logits=logits, value=value)
        return out, ns

    def search(rng_key, emb):
        logits, value = predict(emb)
        root = mctx.RootFnOutput(prior_logits=logits, value=value, embedding=emb)
        if policy == "gumbel":
            kw = {"gumbel_scale": 0.0} if deterministic else {}
            return mctx.gumbel_muzero_policy(None, rng_key, root, recurrent_fn, num_simulations=SIMS, **kw)
        kw = {"dirichlet_fraction": 0.0, "temperature": 1e-6} if deterministic else {}
        return mctx.muzero_policy(None, rng_key, root, recurrent_fn, num_simulations=SIMS, **kw)

    jitted = jax.jit(search)
    keys = list(jax.random.split(jax.random.PRNGKey(seed), 64))
    state = {"i": 0}

    def run(full: bool = False):
        k = keys[state["i"] % len(keys)]
        state["i"] += 1
        out = jitted(k, roots)
        if full:
            return out
        return np.asarray(jax.block_until_ready(out.action))

    return run


def mctx_visits(out) -> np.ndarray:
    return np.asarray(out.search_tree.summary().visit_counts)


# ----------------------------------------------------------------------------------------- LightZero
def make_lightzero(wl: Workload, B: int, policy: str, *, deterministic: bool = False, seed: int = 0):
    import torch
    from easydict import EasyDict
    from lzero.mcts import MuZeroMCTSCtree

    if policy != "puct":
        raise ValueError("the LightZero adapter runs pUCT (MuZeroMCTSCtree) only")
    model = TorchModel(wl, B)
    A = wl.A
    zero_reward = model.recurrent(model.roots, torch.zeros(B, dtype=torch.int64))[0].unsqueeze(1)

    class Net:
        def eval(self):
            return self

        def recurrent_inference(self, latent, action):
            ns = model.dynamics(latent, action)
            logits, value = model.predict(ns)
            return EasyDict(latent_state=ns, policy_logits=logits, value=value.unsqueeze(1),
                            reward=zero_reward)

    cfg = EasyDict(dict(num_simulations=SIMS, pb_c_base=19652, pb_c_init=1.25, discount_factor=GAMMA,
                        root_dirichlet_alpha=0.3, root_noise_weight=0.25, value_delta_max=0.01,
                        env_type="not_board_games", device="cpu",
                        model=EasyDict(support_scale=300, categorical_distribution=False)))
    tree = MuZeroMCTSCtree(cfg)
    tree.inverse_scalar_transform_handle = lambda x: x  # the workload's values are raw
    net = Net()
    legal = [list(range(A)) for _ in range(B)]
    rng = np.random.default_rng(seed)
    roots_np = wl.roots[:B].copy()
    to_play = [-1] * B

    def run(full: bool = False):
        with torch.no_grad():
            logits, value = model.predict(model.roots)
        roots = MuZeroMCTSCtree.roots(B, legal)
        if deterministic:
            roots.prepare_no_noise([0.0] * B, logits.tolist(), to_play)
        else:
            noises = rng.dirichlet([cfg.root_dirichlet_alpha] * A, size=B).astype(np.float32).tolist()
            roots.prepare(cfg.root_noise_weight, noises, [0.0] * B, logits.tolist(), to_play)
        tree.search(roots, net, roots_np, to_play)
        visits = np.asarray(roots.get_distributions(), dtype=np.float64)
        if full:
            return visits, np.asarray(roots.get_values())
        if deterministic:
            return visits.argmax(1)
        p = visits / visits.sum(1, keepdims=True)
        u = rng.random((B, 1))
        return (p.cumsum(1) < u).sum(1)

    return run


MAKERS = {"recede": make_recede, "mctx": make_mctx, "lightzero": make_lightzero}
POLICIES = {"recede": ("puct", "gumbel"), "mctx": ("puct", "gumbel"), "lightzero": ("puct",)}
