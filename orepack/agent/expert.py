"""Expert iteration: the agent learns from its own rollout search, over generated libraries.

Recipe (:class:`ExpertConfig`; docs/agent.md, "Expert iteration"):

* **round 0** is the clone-from-heuristics recipe (:mod:`orepack.agent.train`, BC + DAgger of
  lookahead-/expectimax-contact): the ``--init`` checkpoint (the embedded
  ``agent-library1`` by default);
* **round r > 0**: the round r-1 agent plays with its rollout search as the behaviour policy
  on ``tasks_per_round`` fresh generated tasks (:mod:`orepack.generate`: ore shapes, pool
  sizes and bins vary) plus ``library1_per_round`` library-1 instances, ``envs`` bins each,
  whole episodes, the next ore shown with probability ``p_known`` (OP-2s inputs and playouts
  that start with it) or hidden (OP-1s);
* **labels** (:func:`label_task`): at each visited state the network's top ``search``
  candidates (4 of its 12) are each played out by greedy-contact on the same
  ``rollouts`` sampled ore futures (:class:`~orepack.playouts.Rollouts`, to the end of
  the episode); their mean final PDs ``q`` are the soft targets, the search's choice (best
  ``q``, kept to the network's choice unless better by more than ``margin``) the hard one and
  the move played (with probability ``explore`` a move sampled from the network instead);
* **distil**: ``epochs`` passes over the labels of the last ``keep_rounds`` rounds:
  cross-entropy to ``(1 - soft) * onehot(choice) + soft * softmax(q / tau)`` over the searched
  candidates, plus ``value_coef`` times the squared error of the value head on every searched
  candidate against its playouts' mean density still to come (``q - PD(after)``, x10);
* **resume**: each round writes ``round-R.json/.safetensors`` (the agent), ``labels-R.npz``
  and ``state.json`` into the run folder; run the same command again and it goes on from the
  last finished round.

Label generation is the cost; :func:`label_task` is a plain function of picklable arguments, so
a round's tasks run in this process or as Ray tasks (``ray=ADDRESS``; :mod:`orepack.distributed`).
Seeds: task seeds and episode streams from ``TRAIN_SEEDS`` (:mod:`orepack.generate`), never the
screens' or the reported numbers'.

Why this file is long: the recipe is one loop: label generation (:func:`label_task`),
distillation (:func:`distil`) and the resumable rounds with their files (:func:`train_expert`),
which share :class:`ExpertConfig` and the label format (:data:`LABEL_FIELDS`); what it shares
with the other recipes is in :mod:`.recipe`.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .._jsonio import atomic_path, write_atomic
from ..candidates import OreBank
from ..errors import OrepackError
from ..generate import TRAIN_SEEDS, TaskSpace, generated_task, train_seed
from ..playouts import Rollouts, sample_streams
from ..vector import PackEngine
from .checkpoint import load_agent, save_agent
from .net import INPUTS, AfterStateNet, segment_log_softmax, widen
from .recipe import add_config_args, config_kwargs, fit_step, masked_mse, mean_losses, observe

__all__ = ["ExpertConfig", "label_task", "train_expert", "task_of", "LABEL_FIELDS"]

LABEL_FIELDS = ("maps", "feats", "count", "q", "choice", "vt", "qf")
LIB1_INSTANCES = ("S-5-1", "S-5-2", "S-5-3", "S-5-4", "S-10-1", "S-10-2", "S-15-1", "S-20-1")


@dataclass
class ExpertConfig:
    rounds: int = 12
    """expert-iteration rounds after round 0 (the init checkpoint)"""
    tasks_per_round: int = 6
    """fresh generated tasks per round"""
    library1_per_round: int = 2
    """library-1 instances per round (in turn)"""
    envs: int = 2
    """bins (whole episodes) per task"""
    search: int = 12
    """candidates searched per state (the network's top ones of its 12: all by default)"""
    rollouts: int = 32
    """sampled ore futures per searched candidate (common to all candidates of a state)"""
    targets: str = "values"
    """``values``: the policy target is ``softmax(q / tau_points)`` over the searched
    candidates, q their mean final PDs, no pull toward the network's own choice, and the move
    played is the best q; ``regression``: the logits, centred within their state, regressed
    on the centred q in PD points (squared error; the move played as for ``values``);
    ``choice``: the earlier target, the search's choice kept to the network's unless better by
    ``margin``, mixed with ``softmax(q / tau)`` by ``soft``"""
    tau_points: float = 0.05
    """``targets="values"``: the softmax temperature in PD points"""
    inputs: str = "v2"
    """the network's input set (``orepack.agent.net.INPUTS``); an init of another set is
    widened (``orepack.agent.net.widen``: the same scores, zero weights on the new inputs)"""
    margin: float = 0.002
    """the search leaves the network's choice only for a gain of more than this"""
    explore: float = 0.1
    """probability of playing a move sampled from the network instead of the search's"""
    p_known: float = 0.5
    """probability that a state shows the next ore (OP-2s) instead of hiding it (OP-1s)"""
    tau: float = 0.005
    """temperature of the soft target softmax(q / tau), in PD"""
    soft: float = 0.5
    """weight of the soft target against the search's choice"""
    value_coef: float = 0.5
    epochs: int = 3
    """passes over the kept labels after each round"""
    keep_rounds: int = 3
    """labels of the last rounds distilled on"""
    batch: int = 64
    lr: float = 3e-4
    max_cells: int = 700
    """generated training bins of at most this many cells (cost grows with the cells)"""
    seed: int = 0
    """run seed (< 1000): picks the tasks and every episode stream"""
    space: dict = field(default_factory=dict)
    """TaskSpace overrides (bin_max, pool, scale, ...)"""

    def task_space(self) -> TaskSpace:
        kw = {"bin_max": 40, "max_cells": self.max_cells, **self.space}
        if "kinds" in kw:
            kw["kinds"] = tuple(kw["kinds"])
        if "pool" in kw:
            kw["pool"] = tuple(kw["pool"])
        if "scale" in kw:
            kw["scale"] = tuple(kw["scale"])
        return TaskSpace(**kw)

    def tasks(self, rnd: int) -> list[tuple[str, Any]]:
        """Round ``rnd``'s tasks (``rnd`` >= 1): ``("gen", seed)`` and ``("lib1", id)``."""
        base = (
            TRAIN_SEEDS.start + 1_000_000 + self.seed * 100_000 + (rnd - 1) * self.tasks_per_round
        )
        out: list[tuple[str, Any]] = [("gen", base + i) for i in range(self.tasks_per_round)]
        for i in range(self.library1_per_round):
            out.append(("lib1", LIB1_INSTANCES[((rnd - 1) * self.library1_per_round + i) % 8]))
        return out


def task_of(ref: tuple[str, Any], space: TaskSpace):
    """``(library, instance, bin)`` for PackEngine from a task reference."""
    kind, v = ref
    if kind == "lib1":
        return "library1", v, None
    t = generated_task(int(v), space)
    return t.library, None, t.bin


def pool_mean_area(ref: tuple[str, Any], space: TaskSpace) -> float:
    """The mean cells of the ores of task ``ref``'s pool."""
    from ..ores import resolve_instance

    lib, inst, _ = task_of(ref, space)
    _, pool, _, _ = resolve_instance(lib, inst)
    return float(np.mean([np.asarray(o.matrix).sum() for o in pool]))


def run_labels(run: str | Path, inputs: str | None = None) -> list[dict]:
    """Every labelled state group of the expert-iteration run folder ``run``, round by round.

    With ``inputs`` (an input set of the same maps and features as the run's, v2 or v3 of
    :data:`~orepack.agent.net.INPUTS`), the cells-killed features are re-expressed in that
    set's unit (:data:`~orepack.agent.net.KILLED_UNIT`), from each task's pool (the run's
    ``state.json`` names its tasks), so that labels of a v2 run distil into a v3 network.
    """
    from .net import KILLED_UNIT

    run = Path(run)
    files = sorted(run.glob("labels-*.npz"), key=lambda p: int(p.stem.split("-")[1]))
    state = json.loads((run / "state.json").read_text())
    cfg = ExpertConfig(**state["config"])
    src = cfg.inputs
    if inputs not in (None, src) and (src not in KILLED_UNIT or inputs not in KILLED_UNIT):
        raise ValueError(f"labels of input set {src} cannot be read as {inputs}")
    out = []
    for f in files:
        rnd = int(f.stem.split("-")[1])
        refs = cfg.tasks(rnd)
        for ref, g in zip(refs, _load_labels(f), strict=True):
            if inputs not in (None, src) and len(g["count"]):
                area = pool_mean_area(ref, cfg.task_space())
                unit = {k: area if v == "area" else v for k, v in KILLED_UNIT.items()}
                g["feats"] = g["feats"].copy()
                g["feats"][..., -3:-1] *= unit[src] / unit[inputs]
            out.append(g)
    return out


def _segments(count: torch.Tensor) -> list[tuple[int, int]]:
    starts = (torch.cumsum(count, 0) - count).tolist()
    return list(zip(starts, count.tolist(), strict=True))


def label_task(
    state_dict: dict, net_cfg: dict, ref: tuple[str, Any], seeds: list[int], cfg: dict
) -> dict[str, Any]:
    """Play ``len(seeds)`` episodes of task ``ref`` with the agent + its rollout search and
    label every visited state (module docstring). Returns ``{"shape": (L, W), "maps": (S, K,
    4, L, W) uint8, "feats": (S, K, F), "count": (S,), "q": (S, K) (NaN: not searched),
    "choice": (S,), "vt": (S, K), "qf": (S, K, rollouts) float16 each future's final PD (NaN:
    not searched), "pd": final PDs, "decisions", "seconds"}``."""
    from .net import AgentConfig

    torch.set_num_threads(1)
    c_ = ExpertConfig(**{k: v for k, v in cfg.items() if k in ExpertConfig.__dataclass_fields__})
    net = AfterStateNet(AgentConfig.from_json(net_cfg))
    net.load_state_dict(state_dict)
    net.eval()
    K = net.cfg.top_k
    lib, inst, size = task_of(ref, c_.task_space())
    eng = PackEngine(lib, inst, size, "op2s", num_envs=len(seeds))
    eng.reset(seeds=list(seeds))
    bank = OreBank([o.matrix for o in eng.pool])
    roll = Rollouts(bank)
    L, W = eng.L, eng.W
    rng = np.random.default_rng([seeds[0], 0xE1])
    areas = bank.bank.areas[bank.pool]
    T = 2 * int(np.ceil(L * W / float(areas.min()))) + 64
    out = {f: [] for f in LABEL_FIELDS}
    finals: list[float] = []
    t0 = time.process_time()
    n_dec = 0
    while not bool(eng.done.all()):
        active = ~eng.done
        with torch.inference_mode():
            inp, nxt = observe(eng, bank, c_.p_known, rng, K, net.cfg.inputs)
            c = inp.cand
            logits, _ = net(inp.maps, inp.feats, c.env, eng.B)
            segs = _segments(c.count)
            # the searched candidates of every bin, all bins' playouts in one batch
            tops, afters, streams = [], [], []
            for b, (s, n) in enumerate(segs):
                if not active[b] or n == 0:
                    tops.append(None)
                    continue
                top = torch.topk(logits[s : s + n], min(c_.search, n)).indices
                tops.append(top)
                st = sample_streams(rng, len(bank.pool), c_.rollouts, T, int(nxt[b]))
                afters.append(c.after[s + top].repeat_interleave(c_.rollouts, dim=0))
                streams.append(st.repeat(len(top), 1))
            q_all = (
                roll.run(torch.cat(afters), torch.cat(streams), None) if afters else torch.zeros(0)
            )
        actions = torch.zeros(eng.B, dtype=torch.long)
        a = 0
        for b, (s, n) in enumerate(segs):
            top = tops[b]
            if top is None:
                continue
            m = len(top)
            qf_m = q_all[a : a + m * c_.rollouts].reshape(m, c_.rollouts)
            q = qf_m.mean(dim=1)
            a += m * c_.rollouts
            i = int(torch.argmax(q))
            margin = c_.margin if c_.targets == "choice" else -1.0
            pick = int(top[i]) if float(q[i] - q[0]) > margin else int(top[0])
            qk = np.full(K, np.nan, np.float32)
            vt = np.full(K, np.nan, np.float32)
            qk[top.numpy()] = q.numpy()
            pd_after = c.after[s + top].sum(dim=(1, 2)).numpy() / (L * W)
            vt[top.numpy()] = (q.numpy() - pd_after) * 10
            qf = np.full((K, c_.rollouts), np.nan, np.float16)
            qf[top.numpy()] = qf_m.numpy()
            maps = np.zeros((K, net.cfg.n_maps, L, W), np.uint8)
            feats = np.zeros((K, net.cfg.n_feats), np.float32)
            maps[:n] = (inp.maps[s : s + n].numpy() * 255).round().astype(np.uint8)
            feats[:n] = inp.feats[s : s + n].numpy()
            for f, v in zip(LABEL_FIELDS, (maps, feats, n, qk, pick, vt, qf), strict=True):
                out[f].append(v)
            n_dec += 1
            play = pick
            if rng.random() < c_.explore:
                p = torch.softmax(logits[s : s + n].double(), 0).numpy()
                play = int(rng.choice(n, p=p / p.sum()))
            actions[b] = c.action[s + play]
        res = eng.step(actions)
        for b in (res.terminated | res.truncated).nonzero()[:, 0].tolist():
            finals.append(float(res.final_pd[b]))
    lab = {f: np.stack(v) if v else np.zeros((0,)) for f, v in out.items()}
    lab.update(shape=(L, W), pd=finals, decisions=n_dec, seconds=time.process_time() - t0)
    return lab


# ---------------------------------------------------------------------------- distillation


def _soft_targets(q: np.ndarray, choice: np.ndarray, cfg: ExpertConfig) -> np.ndarray:
    """``(S, K)`` target distributions over the candidates (0 where not searched)."""
    ok = np.isfinite(q)
    tau = cfg.tau_points / 100 if cfg.targets != "choice" else cfg.tau
    z = np.where(ok, (q - np.nanmax(q, axis=1, keepdims=True)) / tau, -np.inf)
    e = np.exp(z)
    soft = e / e.sum(axis=1, keepdims=True)
    if cfg.targets != "choice":
        return soft.astype(np.float32)
    hard = np.zeros_like(soft)
    hard[np.arange(len(q)), choice] = 1
    return ((1 - cfg.soft) * hard + cfg.soft * soft).astype(np.float32)


def _centred_mse(
    logits: torch.Tensor, target: torch.Tensor, ok: torch.Tensor, env: torch.Tensor, n: int
) -> torch.Tensor:
    """Squared error of ``logits`` against ``target`` (PD points), each centred on its
    state's mean over the candidates where ``ok`` (the searched ones): only the differences
    between a state's candidates are fitted."""
    w = ok.double()
    t = torch.where(ok, target, torch.zeros_like(target))
    cnt = torch.zeros(n, dtype=torch.float64).index_add_(0, env, w).clamp(min=1)
    lm = torch.zeros(n, dtype=torch.float64).index_add_(0, env, logits.double() * w) / cnt
    tm = torch.zeros(n, dtype=torch.float64).index_add_(0, env, t * w) / cnt
    err = (logits.double() - lm[env]) - (t - tm[env])
    return ((err**2) * w).sum() / w.sum().clamp(min=1)


def distil(net: AfterStateNet, opt, groups: list[dict], cfg: ExpertConfig, rng) -> dict:
    """``cfg.epochs`` passes over labelled states (lists of :func:`label_task` outputs of
    any bin sizes; each minibatch holds one bin size). Returns the mean losses."""
    net.train()
    by_shape: dict[tuple, list[dict]] = {}
    for g in groups:
        if len(g["count"]):
            by_shape.setdefault(tuple(g["shape"]), []).append(g)
    data = []
    for gs in by_shape.values():
        d = {f: np.concatenate([g[f] for g in gs]) for f in LABEL_FIELDS if f in gs[0]}
        d["target"] = _soft_targets(d["q"], d["choice"], cfg)
        data.append(d)
    losses = []
    for _ in range(cfg.epochs):
        batches = [
            (di, idx)
            for di, d in enumerate(data)
            for perm in [rng.permutation(len(d["count"]))]
            for idx in np.array_split(perm, max(1, int(np.ceil(len(perm) / cfg.batch))))
        ]
        for j in rng.permutation(len(batches)):
            di, idx = batches[j]
            d = data[di]
            cnt = d["count"][idx]
            env = np.repeat(np.arange(len(idx)), cnt)
            slot = np.concatenate([np.arange(n) for n in cnt])
            maps = torch.from_numpy(d["maps"][idx[env], slot]).float() / 255
            feats = torch.from_numpy(d["feats"][idx[env], slot])
            tgt = torch.from_numpy(d["target"][idx[env], slot])
            vt = torch.from_numpy(d["vt"][idx[env], slot])
            envt = torch.from_numpy(env)
            logits, value = net(maps, feats, envt, len(idx))
            logp = segment_log_softmax(logits, envt, len(idx))
            if cfg.targets == "regression":
                qt = torch.from_numpy(d["q"][idx[env], slot]).double()
                ok = torch.isfinite(qt)
                loss_pi = _centred_mse(logits, 100 * qt, ok, envt, len(idx))
            else:
                loss_pi = -(tgt * logp).sum() / len(idx)
            loss_v = masked_mse(value, vt)
            fit_step(net, opt, loss_pi + cfg.value_coef * loss_v)
            losses.append((loss_pi.item(), loss_v.item()))
    net.eval()
    lp = mean_losses(losses)
    return {"loss_pi": lp[0], "loss_v": lp[1]}


# ---------------------------------------------------------------------------- the loop


def _save_labels(path: Path, labs: list[dict]) -> None:
    arrays = {}
    for i, g in enumerate(labs):
        for f in LABEL_FIELDS:
            arrays[f"{i}/{f}"] = g[f]
        arrays[f"{i}/shape"] = np.asarray(g["shape"])
    with atomic_path(path) as tmp, tmp.open("wb") as f:
        np.savez_compressed(f, **arrays)


def _load_labels(path: Path) -> list[dict]:
    z = np.load(path)
    n = len({k.split("/")[0] for k in z.files})
    return [
        {
            **{f: z[f"{i}/{f}"] for f in LABEL_FIELDS if f"{i}/{f}" in z.files},
            "shape": tuple(z[f"{i}/shape"]),
        }
        for i in range(n)
    ]


def _run_tasks(net: AfterStateNet, cfg: ExpertConfig, rnd: int, ray: str | None, log) -> list[dict]:
    sd = {k: v.detach().clone() for k, v in net.state_dict().items()}
    jobs = []
    for ti, ref in enumerate(cfg.tasks(rnd)):
        seeds = [train_seed(cfg.seed, rnd, ti, b) for b in range(cfg.envs)]
        jobs.append((ref, seeds))
    c = asdict(cfg)
    if ray is None:
        out = []
        for ref, seeds in jobs:
            out.append(label_task(sd, net.cfg.to_json(), ref, seeds, c))
            g = out[-1]
            log(
                f"  {ref[0]} {ref[1]} {g['shape'][0]}x{g['shape'][1]}: {g['decisions']} states, "
                f"pd {np.mean(g['pd']):.4f}, {g['seconds']:.0f} s"
            )
        return out
    from ..distributed import gather_in_order, ray_session

    with ray_session(None if ray == "local" else ray) as r:
        task = r.remote(label_task)
        sref = r.put(sd)
        refs = [task.remote(sref, net.cfg.to_json(), ref, seeds, c) for ref, seeds in jobs]
        return gather_in_order(refs, "label generation")


def train_expert(
    cfg: ExpertConfig,
    out: str | Path,
    init: str | Path | None = None,
    ray: str | None = None,
    log=print,
) -> dict:
    """Run (or resume) expert iteration into the folder ``out``; returns ``{"net", "history",
    "path"}`` (``path``: the last round's checkpoint)."""
    from .policy import DEFAULT_AGENT

    torch.set_num_threads(1)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    state_path = out / "state.json"
    state = json.loads(state_path.read_text()) if state_path.exists() else None
    same = lambda c: {k: v for k, v in c.items() if k != "rounds"}  # noqa: E731
    if state is not None and same(state.get("config", {})) != same(asdict(cfg)):
        raise ValueError(
            f"{out} holds a run with another config; use another --out or the same settings"
        )
    init = str(init or DEFAULT_AGENT)
    done = state["rounds_done"] if state else 0
    net, init_meta = load_agent(out / f"round-{done}" if done else init)
    if net.cfg.inputs != cfg.inputs:
        net = widen(net, cfg.inputs)
    torch.manual_seed(cfg.seed * 1000 + done)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    if done and (out / "optimizer.pt").exists():
        opt.load_state_dict(torch.load(out / "optimizer.pt", weights_only=True))
    history = state["history"] if state else []
    for rnd in range(done + 1, cfg.rounds + 1):
        t0 = time.time()
        labs = _run_tasks(net, cfg, rnd, ray, log)
        _save_labels(out / f"labels-{rnd}.npz", labs)
        gen_s = time.time() - t0
        cpu_s = sum(g["seconds"] for g in labs)
        n_states = int(sum(g["decisions"] for g in labs))
        kept = []
        for r_ in range(max(1, rnd - cfg.keep_rounds + 1), rnd + 1):
            kept += labs if r_ == rnd else _load_labels(out / f"labels-{r_}.npz")
        rng = np.random.default_rng([cfg.seed, rnd, 0xD1])
        losses = distil(net, opt, kept, cfg, rng)
        pds = [p for g in labs for p in g["pd"]]
        row = {
            "round": rnd,
            "states": n_states,
            "states_per_cpu_s": n_states / max(cpu_s, 1e-9),
            "label_wall_s": gen_s,
            "label_cpu_s": cpu_s,
            "episode_pd": float(np.mean(pds)) if pds else float("nan"),
            "distil_s": time.time() - t0 - gen_s,
            "kept_states": int(sum(len(g["count"]) for g in kept)),
            **losses,
        }
        history.append(row)
        meta = {
            "modes": ["op1s", "op2s"],
            "env": {
                "library": "generated+library1",
                "bin": None,
                "instances": list(LIB1_INSTANCES),
            },
            "train": {"recipe": "expert-iteration", "round": rnd, "init": init, **asdict(cfg)},
            "steps": int(sum(h["states"] for h in history)),
            "wall_time_s": float(sum(h["label_wall_s"] + h["distil_s"] for h in history)),
            "history": history,
            "init_train": init_meta.get("train"),
        }
        save_agent(out / f"round-{rnd}", net, meta)
        with atomic_path(out / "optimizer.pt") as tmp:
            torch.save(opt.state_dict(), tmp)
        state = {"config": asdict(cfg), "rounds_done": rnd, "history": history, "init": init}
        write_atomic(state_path, json.dumps(state, indent=1) + "\n")
        log(
            f"round {rnd}: {n_states} states ({row['states_per_cpu_s']:.1f}/cpu-s), pd "
            f"{row['episode_pd']:.4f}, loss_pi {losses['loss_pi']:.3f}, loss_v "
            f"{losses['loss_v']:.3f}, label {gen_s:.0f} s, distil {row['distil_s']:.0f} s"
        )
    final = out / f"round-{cfg.rounds}"
    return {"net": net, "history": history, "path": final}


def cli_expert(args) -> int:
    """``orepack train --algo agent --expert --out DIR [--rounds R] [--seed S] [--init CKPT]
    [--ray [ADDRESS]]``: the default recipe (:class:`ExpertConfig`) into ``DIR``, resumed when
    ``DIR`` holds a run; ``--mode``, ``--library`` and ``--steps`` are not used (the recipe
    plays both modes on generated tasks and library 1)."""
    if not 0 <= args.seed < 1000:
        raise OrepackError(f"--seed must be from 0 to 999 for --expert, not {args.seed}")
    kw: dict[str, Any] = {"seed": args.seed}
    if getattr(args, "rounds", None):
        kw["rounds"] = args.rounds
    ray = getattr(args, "ray", None)
    ray = None if ray is None else (ray or "local")
    r = train_expert(
        ExpertConfig(**kw), args.out, init=args.init, ray=ray, log=lambda s: print(s, flush=True)
    )
    print(f"wrote {r['path']}.json")
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m orepack.agent.expert --out runs/exit [--rounds R] [--ray [ADDR]] ...``"""
    import argparse

    ap = argparse.ArgumentParser(description="expert iteration of the after-state agent")
    ap.add_argument("--out", required=True, help="run folder (resumes when it holds a run)")
    ap.add_argument("--init", default=None, help="round-0 agent (default: the embedded one)")
    ap.add_argument("--ray", nargs="?", const="local", default=None)
    add_config_args(ap, ExpertConfig)
    ap.add_argument(
        "--targets", default=ExpertConfig.targets, choices=("values", "regression", "choice")
    )
    ap.add_argument("--inputs", default=ExpertConfig.inputs, choices=tuple(INPUTS))
    ap.add_argument(
        "--space",
        type=json.loads,
        default={},
        help="TaskSpace overrides of the generated tasks, JSON ('{\"bin_max\": 60}')",
    )
    a = ap.parse_args(argv)
    cfg = ExpertConfig(**config_kwargs(a, ExpertConfig))
    r = train_expert(cfg, a.out, init=a.init, ray=a.ray, log=lambda s: print(s, flush=True))
    print(f"wrote {r['path']}.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
