"""MuZero (Schrittwieser et al. 2020): learned latent dynamics searched by batched MCTS, in self-play.

The recipe composes the pieces below it and adds no search code::

    MuZeroNet (models: representation / dynamics / prediction, categorical h(x) heads)
        -> MuZeroSearch or GumbelMuZeroSearch (planners.mcts) over net.root / net.recurrent

What lives here: the value targets (:func:`n_step_targets`), the K-step unrolled loss
(:func:`muzero_loss`, dynamics gradient scaled by 1/2, each unrolled step's loss by 1/K), the replay of
searched games (:class:`MuZeroReplay`, prioritised optionally), self-play over ``num_envs`` environments
searched together in one batched search, evaluation (returns, or games against the perfect tic-tac-toe
player) and the run directory (:class:`~recede.algos.RunDir`: config, metrics, safetensors checkpoints,
one replay file per game, ``resume``).

Two-player games (``tictactoe``, ``connect4``) are played by one agent against itself; observations and rewards are
from the mover's point of view, the search runs with ``zero_sum=True``, and the value targets flip sign
per ply (:func:`n_step_targets` with ``zero_sum=True``).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from recede._io import save_checkpoint
from recede.algos._agent import Agent, EvalResult, check_finite_losses, read_saved_agent
from recede.algos._run import open_run, register_recipe
from recede.algos.muzero._config import MuZeroConfig, muzero_preset
from recede.algos.muzero._envs import legal_mask, make_discrete_env
from recede.algos.muzero._evaluation import evaluate_returns, play_vs_expert
from recede.algos.muzero._loss import muzero_loss
from recede.algos.muzero._replay import MuZeroBatch, MuZeroReplay
from recede.models._muzero import MuZeroNet, MuZeroNetConfig, support_to_scalar
from recede.planners.mcts import GumbelMuZeroSearch, MuZeroSearch, SearchResult

__all__ = ["MuZero"]


class MuZero(Agent):
    """The MuZero recipe: self-play with a batched tree search over a learned model, and its training.

    Args:
        env: the environment's name (overrides ``config.env`` when given).
        config: a :class:`MuZeroConfig` (default: ``muzero_preset(env)``).
        run_dir: a run directory to write (config, metrics, checkpoints, replay); None keeps everything
            in memory.
        resume: continue the run in ``run_dir`` from its last checkpoint (and all its stored games); budgets in
            ``overrides`` are applied, other changes refused (:func:`~recede.algos.resume_config`).
        tensorboard: also log to ``run_dir/tb``.
        preset: the preset's name, recorded in ``config.json``.
        **overrides: settings replacing the config's.
    """

    algo = "muzero"

    def __init__(self, env: str | None = None, *, config: MuZeroConfig | None = None,
                 run_dir: str | os.PathLike | None = None, resume: bool = False, tensorboard: bool = True,
                 preset: str | None = None, **overrides: Any) -> None:
        if config is None and not resume:
            if env is None:
                raise ValueError("MuZero needs env or config")
            config = muzero_preset(env)
        changes = {**({"env": env} if env is not None else {}), **overrides}
        self.run, config = open_run(run_dir, algo=self.algo, config_cls=MuZeroConfig, config=config, changes=changes,
                                    resume=resume, tensorboard=tensorboard, preset=preset)
        self.config = c = config
        probe = make_discrete_env(c.env, c.max_episode_steps)
        self.num_actions = int(probe.action_space.n)
        self.obs_shape = tuple(int(x) for x in probe.observation_space.shape)
        symmetries = getattr(probe.unwrapped, "symmetries", None) if c.augment else None
        if c.augment and symmetries is None:
            raise ValueError(f"augment=True needs an env with board symmetries; {c.env!r} has none")
        probe.close()
        torch.manual_seed(c.seed)
        self.net_config = MuZeroNetConfig(obs_shape=self.obs_shape, num_actions=self.num_actions, **c.net)
        self.net = MuZeroNet(self.net_config, discount=c.discount)
        self.optim = torch.optim.Adam(self.net.parameters(), lr=c.lr, weight_decay=c.weight_decay)
        self.rng = np.random.default_rng(c.seed)
        self.search_train = self._make_search(training=True, seed=c.seed)
        self.search_eval = self._make_search(training=False, seed=c.seed + 1)
        self.env_steps = self.updates = self.games = 0
        self.train_seconds = 0.0
        self._update_credit = 0.0
        self.last: dict[str, Any] = {}
        self.last_row: dict[str, Any] | None = None
        self.replay = MuZeroReplay(c, self.num_actions, None if self.run is None else self.run.replay_dir,
                                   symmetries=symmetries)
        if self.run is not None:
            if resume and self.run.has_checkpoint():
                tensors, state = self.run.load_checkpoint()
                self._load_state(tensors, state)
                self.run.set_rows(state.get("metrics_rows", []))
            elif not resume:
                self.run.write_config({"algo": "muzero", "env": c.env, "config": c.to_dict(),
                                       "net": self.net_config.to_dict()})

    # ------------------------------------------------------------------------------ search
    def _make_search(self, *, training: bool, seed: int, simulations: int | None = None) -> Any:
        c = self.config
        sims = simulations or (c.num_simulations if training else c.eval_simulations)
        if c.search == "gumbel":
            return GumbelMuZeroSearch(num_simulations=sims, max_considered_actions=c.max_considered_actions,
                                      gumbel_scale=1.0 if training else 0.0, zero_sum=c.zero_sum, seed=seed)
        return MuZeroSearch(num_simulations=sims, dirichlet_alpha=c.dirichlet_alpha,
                            dirichlet_fraction=c.dirichlet_fraction if training else 0.0,
                            temperature=c.temperature if training else 0.0, zero_sum=c.zero_sum, seed=seed)

    def search(self, obs: Any, legal: Any = None, *, training: bool = False, simulations: int | None = None,
               seed: int | None = None) -> SearchResult:
        """Search ``B`` roots from real observations ``obs [B, *obs_shape]``.

        Args:
            legal: ``[B, A]`` bool, True where a move is legal (None: all).
            training: the self-play search (root noise, sampled action) instead of the evaluation one.
            simulations: a one-off evaluation search with this many simulations.
            seed: a one-off evaluation search with this seed.
        """
        obs_t = torch.as_tensor(np.asarray(obs, np.float32))
        if obs_t.dim() == len(self.obs_shape):
            raise ValueError(f"obs must be batched: [B, {', '.join(map(str, self.obs_shape))}], "
                             f"got {tuple(obs_t.shape)}")
        self.net.eval()
        logits, value, state = self.net.root(obs_t)
        invalid = None if legal is None else ~torch.as_tensor(np.asarray(legal, bool))
        if simulations is not None or seed is not None:
            s = self._make_search(training=training, seed=self.config.seed + 1 if seed is None else seed,
                                  simulations=simulations)
        else:
            s = self.search_train if training else self.search_eval
        return s(self.net.recurrent, logits, value, state, invalid_actions=invalid)

    def act(self, obs: Any, action_mask: Any = None, *, simulations: int | None = None) -> np.ndarray:
        """The evaluation action (no noise) for one observation ``[*obs_shape]`` (an int64 scalar array) or a
        batch ``[B, *obs_shape]`` (``[B]``); ``action_mask`` ``[A]`` / ``[B, A]`` marks the legal moves."""
        x = np.asarray(obs, np.float32)
        if x.ndim == len(self.obs_shape):
            mask = None if action_mask is None else np.asarray(action_mask, bool)[None]
            return self.search(x[None], mask, simulations=simulations).action.numpy()[0]
        return self.search(x, action_mask, simulations=simulations).action.numpy()

    def make_env(self, *, render_mode: str | None = None) -> Any:
        """A fresh env of the run's task, cut at the run's ``max_episode_steps``."""
        return make_discrete_env(self.config.env, self.config.max_episode_steps, render_mode=render_mode)

    @property
    def episode_limit(self) -> int:  # type: ignore[override]
        env = self.make_env()
        limit = getattr(env.spec, "max_episode_steps", None) if env.spec is not None else None
        env.close()
        return int(limit or self.config.max_episode_steps or (self.num_actions if self.config.zero_sum else 1000))

    def reset(self, seed: int | None = None) -> None:
        """Restart the evaluation search's randomness from ``seed`` (default: the config's seed + 1)."""
        self.search_eval.generator.manual_seed(self.config.seed + 1 if seed is None else int(seed))

    @property
    def is_board_game(self) -> bool:
        """A two-player game with an expert to play against (evaluated in games, not returns)."""
        env = self.make_env()
        has = self.config.zero_sum and hasattr(env.unwrapped, "expert_move")
        env.close()
        return bool(has)

    def evaluate(self, episodes: int = 5, *, seed: int = 12_345, video: str | os.PathLike | None = None,
                 max_steps: int | None = None, callback: Any = None, **act_kwargs: Any) -> EvalResult:
        """Board games: ``episodes`` games per side against the expert (``video``: a GIF of one game as first
        player); other tasks: the shared episode loop (:meth:`Agent.evaluate`)."""
        if not self.is_board_game:
            return super().evaluate(episodes, seed=seed, video=video, max_steps=max_steps, callback=callback,
                                    **act_kwargs)
        sims = act_kwargs.get("simulations")
        games: list[tuple[float, int]] = []  # (score, agent moves) per game: first-player games, then second
        first = play_vs_expert(self, episodes, agent_first=True, simulations=sims, seed=seed, record=games)
        second = play_vs_expert(self, episodes, agent_first=False, simulations=sims, seed=seed + 1, record=games)
        out = None
        if video is not None:
            out = str(self._board_video(video, seed))
        scores, moves = (tuple(x) for x in zip(*games, strict=True))
        return EvalResult(scores, moves, sum(moves), 1, out, {"first": first, "second": second})

    def _board_video(self, path: str | os.PathLike, seed: int) -> Path:
        """A GIF of one game against the expert, the agent moving first (one frame a move)."""
        from recede.algos._video import save_gif

        env = self.make_env(render_mode="rgb_array")
        board = env.unwrapped
        rng = np.random.default_rng(seed)
        obs, info = env.reset(seed=seed)
        frames, done = [env.render()], False
        while not done:
            a = self.act(obs, info["action_mask"]) if board.to_play == 0 else board.expert_move(rng)
            obs, _, done, _, info = env.step(int(a))
            frames.append(env.render())
        frames += [frames[-1]] * 2  # hold the final position
        env.close()
        return save_gif(path, frames, fps=int(env.metadata.get("render_fps", 2)))

    # ------------------------------------------------------------------------------ training
    def update(self) -> dict[str, Any]:
        """One gradient step on a sampled batch; returns the loss parts."""
        self.net.train()
        lr = self.learning_rate()
        for group in self.optim.param_groups:
            group["lr"] = lr
        batch = self.replay.sample(self.config.batch_size, self.rng)
        if batch.boot_obs is not None:
            batch = batch.with_values(self.fresh_values(batch))
        loss, info = muzero_loss(self.net, batch, value_loss_weight=self.config.value_loss_weight)
        check_finite_losses("MuZero", self.updates, {k: info[k] for k in ("value_loss", "reward_loss", "policy_loss")}
                            | {"total loss": loss})
        self.optim.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.net.parameters(), 5.0)
        self.optim.step()
        self.replay.update_priorities(batch.index, info.pop("priority"))
        self.updates += 1
        return info

    @torch.no_grad()
    def fresh_values(self, batch: MuZeroBatch) -> torch.Tensor:
        """``[N, K+1]`` value targets whose bootstrap ``v_{t+n}`` is the network's value now (value reanalyse):
        ``part + weight * v(boot_obs)``; targets past a terminal state stay 0."""
        N, K1 = batch.boot_weight.shape
        flat = batch.boot_obs.reshape((N * K1,) + tuple(batch.boot_obs.shape[2:]))
        _, vlog = self.net.predict(self.net.represent(flat))
        v = support_to_scalar(vlog, self.net.support_size).reshape(N, K1)
        return batch.value_part + batch.boot_weight * v

    def learning_rate(self) -> float:
        """The learning rate at the current env step (``lr_schedule``)."""
        c = self.config
        if c.lr_schedule == "constant":
            return c.lr
        frac = min(self.env_steps / c.env_steps, 1.0)
        return c.lr * (c.lr_final + (1.0 - c.lr_final) * 0.5 * (1.0 + math.cos(math.pi * frac)))

    def train(self, *, callback: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
        """Self-play and learn until ``config.env_steps`` (or ``max_minutes``); returns a summary.

        ``callback`` receives events: ``{"event": "step", "env_steps", "loss", ...}`` after each batched
        step and ``{"event": "report", ...}`` with each metrics row.
        """
        c = self.config
        play = _SelfPlay(self)
        losses: list[float] = []
        start = time.perf_counter()
        t0 = self.train_seconds
        next_report = (self.env_steps // c.report_every + 1) * c.report_every
        stopped_by = None
        nonfinite = 0  # the training search's non-finite model answers since the last report
        while self.env_steps < c.env_steps:
            if c.max_minutes is not None and self.train_seconds >= 60.0 * c.max_minutes:
                stopped_by = "max_minutes"
                break
            res = self.search(play.obs, play.legal, training=True)
            nonfinite += int(res.nonfinite.sum())
            play.store(play.step(self._self_play_actions(res, play.moves_made()), res))
            self.env_steps += c.num_envs
            losses += self._learn_from_replay()
            self.train_seconds = t0 + time.perf_counter() - start
            if callback is not None:
                callback({"event": "step", "env_steps": self.env_steps, "updates": self.updates,
                          "games": self.games, "loss": self.last.get("loss", float("nan")),
                          "return": float(np.mean(play.returns[-50:])) if play.returns else float("nan"),
                          "steps_per_s": self.env_steps / max(self.train_seconds, 1e-9)})
            if self.env_steps >= next_report or self.env_steps >= c.env_steps:
                next_report = (self.env_steps // c.report_every + 1) * c.report_every
                row = self._report(play.returns, play.lengths, losses, nonfinite)
                play.returns, play.lengths, losses, nonfinite = [], [], [], 0
                if callback is not None:
                    callback({"event": "report", **row})
        play.close()
        reported = self.run.rows[-1] if self.run is not None and self.run.rows else self.last_row
        if reported is not None and reported.get("env_steps") == self.env_steps:
            row = dict(reported)  # nothing new since the last report (or a resumed run that was complete)
        else:
            row = self._report(play.returns, play.lengths, losses, nonfinite)
            if callback is not None:
                callback({"event": "report", **row})
        if self.run is not None:
            self.run.close()
        return {**row, "stopped_by": stopped_by}

    def _self_play_actions(self, res: SearchResult, moves_made: np.ndarray) -> np.ndarray:
        """``[B]`` moves to play: the training search's (noisy) sample, or after ``explore_moves`` plies of a game
        its noise-free best (the top improved policy among the most visited)."""
        acts = res.action.numpy()
        c = self.config
        if c.explore_moves is not None:
            late = moves_made >= c.explore_moves
            if late.any():
                visits = res.visit_counts
                top = visits == visits.max(dim=1, keepdim=True).values
                best = res.action_weights.masked_fill(~top, -1.0).argmax(dim=1).numpy()
                acts = np.where(late, best, acts)
        return acts

    def _learn_from_replay(self) -> list[float]:
        """The updates this batched step has earned (``updates_per_step`` per env step, after the warm-up)."""
        c = self.config
        losses: list[float] = []
        if self.env_steps >= c.warmup_steps and len(self.replay) > 0:
            self._update_credit += c.updates_per_step * c.num_envs
            while self._update_credit >= 1.0:
                self._update_credit -= 1.0
                info = self.update()
                losses.append(info["loss"])
                self.last = info
        return losses

    def _report(self, returns: list[float], lengths: list[int], losses: list[float],
                nonfinite: int = 0) -> dict[str, Any]:
        row: dict[str, Any] = {"env_steps": self.env_steps, "updates": self.updates, "games": self.games,
                               "wall_s": round(self.train_seconds, 1), "nonfinite": nonfinite,
                               "train_return": float(np.mean(returns)) if returns else float("nan"),
                               "train_length": float(np.mean(lengths)) if lengths else float("nan"),
                               "loss": float(np.mean(losses)) if losses else float("nan")}
        for k in ("value_loss", "reward_loss", "policy_loss"):
            row[k] = self.last.get(k, float("nan"))
        row.update(self.evaluation_row(self.config.eval_games))
        self.last_row = row
        if self.run is not None:
            self.run.log(row, step=self.env_steps)
            self.save_checkpoint()
            if self.is_board_game:
                self._plot([{**r, "lost": r.get("first_losses", 0) + r.get("second_losses", 0)}
                            for r in self.run.rows], key="lost", ylabel="games lost to the expert (both sides)")
            else:
                self._plot(key="eval_return", ylabel="evaluation return")
        return row

    # ------------------------------------------------------------------------------ evaluation
    def evaluation_row(self, games: int, *, simulations: int | None = None, seed: int = 12345) -> dict[str, Any]:
        """Board games: ``games`` games per side against the game's expert player (tic-tac-toe's perfect
        minimax, Connect Four's alpha-beta); otherwise the mean return of ``games`` episodes. Returns the
        figures as a dict."""
        if self.is_board_game:
            first = play_vs_expert(self, games, agent_first=True, simulations=simulations, seed=seed)
            second = play_vs_expert(self, games, agent_first=False, simulations=simulations, seed=seed + 1)
            return {"eval_games": games, **{f"first_{k}": v for k, v in first.items()},
                    **{f"second_{k}": v for k, v in second.items()}}
        rets = evaluate_returns(self, games, simulations=simulations, seed=seed)
        return {"eval_return": float(np.mean(rets)), "eval_return_min": float(np.min(rets)), "eval_episodes": games}

    # ------------------------------------------------------------------------------ checkpoints
    def state_tensors(self) -> dict[str, torch.Tensor]:
        tensors = {f"net.{k}": v.detach().clone() for k, v in self.net.state_dict().items()}
        for i, st in self.optim.state_dict()["state"].items():
            for k, v in st.items():
                tensors[f"optim.{i}.{k}"] = torch.as_tensor(v).clone()
        tensors["rng.search_train"] = self.search_train.generator.get_state()
        tensors["rng.search_eval"] = self.search_eval.generator.get_state()
        return tensors

    def state_json(self) -> dict[str, Any]:
        groups = []
        for g in self.optim.state_dict()["param_groups"]:
            groups.append({k: (list(v) if isinstance(v, tuple) else v) for k, v in g.items()})
        return {"algo": self.algo, "env_steps": self.env_steps, "updates": self.updates, "games": self.games,
                "train_seconds": self.train_seconds, "update_credit": self._update_credit,
                "rng": self.rng.bit_generator.state, "param_groups": groups, "config": self.config.to_dict(),
                "net": self.net_config.to_dict()}

    def save(self, path: str | os.PathLike) -> Path:
        """Write the agent (weights, optimiser, counters, generators) to folder ``path``."""
        return self.save_checkpoint(path)

    def save_checkpoint(self, path: str | os.PathLike | None = None) -> Path:
        """Write the weights, optimiser, counters and generators (``run_dir/checkpoints/latest`` by default)."""
        if path is None:
            if self.run is None:
                raise ValueError("save_checkpoint needs a path when the agent has no run directory")
            return self.run.save_checkpoint(self.state_tensors(), self.state_json())
        return save_checkpoint(path, self.state_tensors(), self.state_json())

    def _load_state(self, tensors: dict[str, torch.Tensor], state: dict[str, Any]) -> None:
        self.net.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("net.")})
        opt_state: dict[int, dict[str, torch.Tensor]] = {}
        for k, v in tensors.items():
            if k.startswith("optim."):
                _, i, name = k.split(".", 2)
                opt_state.setdefault(int(i), {})[name] = v
        groups = [{k: (tuple(v) if k == "betas" else v) for k, v in g.items()} for g in state["param_groups"]]
        if opt_state:
            self.optim.load_state_dict({"state": opt_state, "param_groups": groups})
        self.search_train.generator.set_state(tensors["rng.search_train"])
        self.search_eval.generator.set_state(tensors["rng.search_eval"])
        self.env_steps, self.updates, self.games = state["env_steps"], state["updates"], state["games"]
        self.train_seconds = float(state["train_seconds"])
        self._update_credit = float(state.get("update_credit", 0.0))
        self.rng.bit_generator.state = state["rng"]

    @classmethod
    def load(cls, path: str | os.PathLike, *, planning: Mapping[str, Any] | None = None, **_: Any) -> MuZero:
        """Rebuild a trained agent from a run directory or a checkpoint folder (no training state needed); it
        searches as saved, or with the ``planning`` settings changed (``MuZeroConfig.PLANNING``:
        ``{"eval_simulations": 200}``)."""
        tensors, state = read_saved_agent(path, cls.algo)
        agent = cls(config=MuZeroConfig.from_dict(state["config"]).with_planning(planning))
        agent._load_state(tensors, state)
        agent.net.eval()
        return agent


def _load_run(path: str | os.PathLike, **kwargs: Any) -> MuZero:
    return MuZero.load(path, **kwargs)


register_recipe("muzero", _load_run)


class _SelfPlay:
    """``B`` self-play games played side by side: their envs, current observations ``obs [B, ...]`` and legal
    moves ``legal [B, A]``, the game records being collected, and the finished games' returns and lengths."""

    def __init__(self, agent: MuZero) -> None:
        c = agent.config
        self.agent, self.A = agent, agent.num_actions
        self.envs = [make_discrete_env(c.env, c.max_episode_steps) for _ in range(c.num_envs)]
        seed0 = c.seed * 100_003 + agent.games
        self.obs = np.zeros((c.num_envs, *agent.obs_shape), np.float32)
        self.legal = np.ones((c.num_envs, self.A), bool)
        self.games: list[dict[str, list]] = []
        for i, e in enumerate(self.envs):
            o, info = e.reset(seed=seed0 + i)
            self.obs[i], self.legal[i] = o, legal_mask(info, self.A)
            self.games.append(self._fresh(o))
        self.next_seed = seed0 + c.num_envs
        self.returns: list[float] = []
        self.lengths: list[int] = []

    @staticmethod
    def _fresh(obs: np.ndarray) -> dict[str, list]:
        return {"obs": [obs], "action": [], "reward": [], "policy": [], "value": []}

    def moves_made(self) -> np.ndarray:
        """``[B]`` plies played so far in each current game."""
        return np.array([len(g["action"]) for g in self.games])

    def step(self, acts: np.ndarray, res: SearchResult) -> list[tuple[int, bool]]:
        """Play ``acts [B]`` and record them with the search's policy and root value; returns the finished games
        as ``(row, terminated)``."""
        pol, rv = res.action_weights.numpy(), res.root_value.numpy()
        done_rows = []
        for i, e in enumerate(self.envs):
            o, r, term, trunc, info = e.step(int(acts[i]))
            g = self.games[i]
            g["action"].append(int(acts[i]))
            g["reward"].append(float(r))
            g["policy"].append(pol[i])
            g["value"].append(float(rv[i]))
            g["obs"].append(o)
            if term or trunc:
                done_rows.append((i, bool(term)))
            else:
                self.obs[i], self.legal[i] = o, legal_mask(info, self.A)
        return done_rows

    def store(self, done_rows: list[tuple[int, bool]]) -> None:
        """Put the finished games into the replay (a truncated game bootstraps from the network's value of its
        last position) and start new ones in their rows."""
        if not done_rows:
            return
        agent = self.agent
        final = np.stack([self.games[i]["obs"][-1] for i, _ in done_rows]).astype(np.float32)
        with torch.no_grad():
            agent.net.eval()
            boot = agent.net.root(torch.from_numpy(final))[1].numpy()
        for (i, term), bv in zip(done_rows, boot, strict=True):
            g = self.games[i]
            agent.replay.add(np.stack(g["obs"]), np.array(g["action"]), np.array(g["reward"]),
                             np.stack(g["policy"]), np.array(g["value"] + [0.0 if term else float(bv)]),
                             terminated=term)
            agent.games += 1
            self.returns.append(float(np.sum(g["reward"])))
            self.lengths.append(len(g["action"]))
            o, info = self.envs[i].reset(seed=self.next_seed)
            self.next_seed += 1
            self.obs[i], self.legal[i] = o, legal_mask(info, self.A)
            self.games[i] = self._fresh(o)

    def close(self) -> None:
        for e in self.envs:
            e.close()
