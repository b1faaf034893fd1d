"""Learned bidding inside CBBA (thesis chapter V): observation, bundle construction, models,
training, checkpoints, conformance and feasibility."""

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from swarm.algorithms import get
from swarm.algorithms.cbba import CBBA, insertion_costs
from swarm.algorithms.learned import CHECKPOINT_DIR, LearnedLSTM, build_bundles, observe
from swarm.algorithms.protocol import RobotMachine
from swarm.algorithms import learned_nets as nets
from swarm.algorithms.learned_features import FEATURE_NAMES, N_FEATURES, reference_bids
from swarm.engine import run_sync
from swarm.views import params_for, robot_view, team_view
from swarm.world import World, generate_mt

SHIPPED = ["learned-lstm", "learned-nam"]      # their checkpoints ship in the package (git-tracked)


@pytest.fixture(scope="module")
def random_ckpt(tmp_path_factory):
    """An untrained LSTM bidder (the structure tests do not depend on trained weights)."""
    path = tmp_path_factory.mktemp("ckpt") / "lstm.npz"
    params = nets.init_params("lstm", N_FEATURES, 8, np.random.default_rng(0))
    nets.save_npz(path, "lstm", params, {"hidden": 8, "n_features": N_FEATURES, "format": 1})
    return path


def _state(world, ckpt):
    alg = LearnedLSTM(checkpoint=ckpt)
    return alg, alg.init(team_view(world, params_for(world)))


def test_observation_shapes_and_masking(random_ckpt):
    w = generate_mt(4, seed=7)
    alg, st = _state(w, random_ckpt)
    x, inb = observe(st)
    assert x.shape == (4, w.n_tasks, N_FEATURES) and len(FEATURE_NAMES) == N_FEATURES
    assert not inb.any() and np.isfinite(x).all()
    # robot 0 bids high on tasks 0 and 1 only: both enter its bundle, nobody else's
    bids = np.full((4, w.n_tasks), -1.0)
    bids[0, [0, 1]] = [2.0, 1.5]
    st2 = build_bundles(st, bids)
    assert list(st2.bundle[0, :2]) == [0, 1] and st2.length.tolist() == [2, 0, 0, 0]
    assert st2.y[0, 0] == 2.0 and st2.z[0, 1] == 0
    x2, inb2 = observe(st2)
    assert inb2[0, [0, 1]].all() and inb2.sum() == 2
    assert (x2[0, [0, 1], FEATURE_NAMES.index("in_bundle")] == 1).all()
    assert (x2[0, [0, 1], FEATURE_NAMES.index("z_me")] == 1).all()
    assert x2[0, 0, FEATURE_NAMES.index("insert")] == 0.0          # masked insertion cost
    # tasks already in the bundle are masked (-inf): a huge bid on them changes nothing
    bids2 = np.full((4, w.n_tasks), -1.0)
    bids2[0, 0] = 100.0
    st3 = build_bundles(st2, bids2)
    assert st3.length[0] == 2 and st3.y[0, 0] == 2.0
    # h_ij = 1(c_ij > y_ij) is strict: a tie with the winning bid robot 1 knows (0) is no bid
    bids3 = np.full((4, w.n_tasks), -1.0)
    bids3[1, 0] = 0.0
    bids3[1, 1] = 1e-9
    got = build_bundles(st2, bids3)
    assert got.length[1] == 1 and got.bundle[1, 0] == 1
    # never more than L_t tasks
    st4 = build_bundles(st, np.ones((4, w.n_tasks)))
    assert (st4.length == w.max_tasks).all()


def test_hand_built_policy_reproduces_greedy_choices(random_ckpt):
    """bids = K - insertion cost, computed once (Algorithm 1): before any consensus a robot
    takes its L_t cheapest tasks in order, each inserted where it adds the least distance."""
    rng = np.random.default_rng(3)
    w = World(rng.uniform(0, 30, (2, 2)), rng.uniform(0, 30, (6, 2)), "mt", max_tasks=3)
    alg, st = _state(w, random_ckpt)
    delta, _ = insertion_costs(st.d_robot, st.d_task, st.path, st.length)
    st2 = build_bundles(st, st.K - delta)
    assert list(st2.bundle[0]) == list(np.argsort(w.robot_task[0])[:3])
    # the path is the greedy least-insertion path of those tasks
    path = []
    for j in st2.bundle[0]:
        costs = [w.path_cost(0, path[:n] + [int(j)] + path[n:]) for n in range(len(path) + 1)]
        path.insert(int(np.argmin(costs)), int(j))
    assert list(st2.path[0]) == path
    # the reference bidder's first choice of every robot is CBBA's first bundle task
    w = generate_mt(5, seed=11)
    alg, st = _state(w, random_ckpt)
    x, _ = observe(st)
    ref = build_bundles(st, reference_bids(x))
    cb = CBBA().select(CBBA().init(team_view(w, params_for(w))))
    assert (ref.length == 1).all()
    assert ref.bundle[:, 0].tolist() == cb.bundle[:, 0].tolist()


@pytest.mark.parametrize("policy", nets.POLICIES)
@pytest.mark.parametrize("arch", nets.ARCHS)
def test_torch_and_numpy_give_the_same_bids(arch, policy, tmp_path):
    torch = pytest.importorskip("torch")
    from swarm.learn.models import Actor, TORCH
    actor = Actor(arch, hidden=16, seed=5, policy=policy)
    rng = np.random.default_rng(0)
    for name, v in actor.p.items():          # a non-zero head, so the network matters
        if name in ("head_w2", "nam_w3"):
            v.data.normal_(0.0, 0.5, generator=torch.Generator().manual_seed(1))
    x = rng.normal(size=(3, 7, N_FEATURES))
    x[..., [7, 18]] = rng.random((3, 7, 2)) < 0.5        # binary features: in bundle, winnable
    mask = np.ones((3, 7))
    mask[2, 5:] = 0.0
    p = actor.numpy_params()
    mem_np = (rng.normal(size=(3, 7, 16)), rng.normal(size=(3, 7, 16))) if actor.recurrent else ()
    b_np, m_np = nets.forward(arch, p, x, mask, mem_np, **actor.head())
    with torch.no_grad():
        tp = {k: torch.tensor(v) for k, v in p.items()}
        mem_t = tuple(torch.tensor(m) for m in mem_np)
        b_t, m_t = nets.forward(arch, tp, torch.tensor(x), torch.tensor(mask), mem_t, TORCH,
                                **actor.head())   # float64
        b_32, _ = actor(torch.tensor(x, dtype=torch.float32), torch.tensor(mask, dtype=torch.float32),
                        tuple(m.float() for m in mem_t))
    assert np.allclose(b_np, b_t.numpy(), atol=1e-9)
    assert np.allclose(b_np, b_32.numpy(), atol=1e-5)
    for a, b in zip(m_np, m_t):
        assert np.allclose(a, b.numpy(), atol=1e-9)
    # a saved and reloaded checkpoint gives the same bids (float32 storage: to ~1e-6)
    actor.save_npz(tmp_path / "a.npz")
    arch2, p2, cfg = nets.load_npz(tmp_path / "a.npz")
    assert arch2 == arch and cfg["hidden"] == 16 and nets.head_settings(cfg) == actor.head()
    b2, _ = nets.forward(arch, p2, x, mask, mem_np, **nets.head_settings(cfg))
    assert np.allclose(b_np, b2, atol=1e-6)
    b3, _ = nets.forward(arch, nets.load_npz(tmp_path / "a.npz")[1], x, mask, mem_np, **nets.head_settings(cfg))
    assert np.array_equal(b2, b3)


def test_the_settling_iteration_is_part_of_the_checkpoint(tmp_path):
    """A checkpoint stores the iteration from which its bids are DMG-capped, and the robots'
    bidder applies it: zero-head actors (the reference bidder) saved with anneal 3 and 8 bid
    exactly reference_bids(o, 3) and reference_bids(o, 8), on a state where those differ."""
    pytest.importorskip("torch")
    from swarm.learn.models import Actor
    from swarm.algorithms.learned import LearnedNAM, model_key
    from swarm.algorithms.protocol import Inbox
    paths = {}
    for anneal in (3, 8):
        paths[anneal] = tmp_path / f"nam{anneal}.npz"
        Actor("nam", hidden=4, seed=0, anneal=anneal).save_npz(paths[anneal])
        assert nets.load_npz(paths[anneal])[2]["anneal"] == anneal
    found = False
    for seed in range(20):
        w = generate_mt(5, seed=seed)
        alg = CBBA()
        st = LearnedNAM(checkpoint=paths[3]).init(team_view(w, params_for(w)))
        for _ in range(6):                 # a few reference rounds, then look at round 5
            st = build_bundles(st, reference_bids(observe(st)[0], 3))
            st = alg.consensus(st, Inbox(alg.outgoing(st), None))
        st.round[:] = 5
        x, _ = observe(st)
        r3, r8 = reference_bids(x, 3), reference_bids(x, 8)
        for anneal, want in ((3, r3), (8, r8)):
            got, _ = LearnedNAM().bids(replace(st, model=model_key(paths[anneal])))
            assert np.array_equal(got, want)
        if not np.array_equal(r3, r8):
            found = True
            break
    assert found, "no state where the settling iteration changes the reference bids"


@pytest.mark.slow
def test_tiny_training_run_writes_a_loadable_checkpoint(tmp_path):
    pytest.importorskip("torch")
    from swarm.learn.ppo import Args, train
    args = Args(name="tiny", arch="lstm", hidden=8, runs=str(tmp_path / "runs"), cache=str(tmp_path / "cache"),
                policy="bid", advantage="gae", imitation_rounds=0, train_sizes="5", train_worlds=3, dev_worlds=2, max_iterations=12, eval_max_iterations=12, bc_rounds=1,
                bc_episodes=2, bc_epochs=1, updates=2, episodes_per_update=2, minibatches=1,
                update_epochs=1, eval_every=1, progress=False)
    history = train(args)
    out = tmp_path / "runs" / "tiny"
    for name in ("checkpoint.pt", "best.npz", "last.npz", "history.json", "curve.png"):
        assert (out / name).exists(), name
    assert history["update"] == 2 and len(history["eval"]) == 3
    assert json.loads((out / "history.json").read_text())["phase"] == "ppo"
    # the checkpoint drives the execution path, and a second load gives identical bids
    w = generate_mt(3, seed=1)
    a = run_sync(w, "learned-lstm", params={"checkpoint": str(out / "last.npz")}, max_iterations=30,
                 record_history=True)
    b = run_sync(w, "learned-lstm", params={"checkpoint": str(out / "last.npz")}, max_iterations=30,
                 record_history=True)
    assert a.history == b.history
    # resuming with more updates continues from the saved update count
    args.updates = 3
    assert train(args)["update"] == 3


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_bidders_give_conflict_free_feasible_assignments(name):
    for n, seed in ((5, 1), (5, 2), (10, 3)):
        w = generate_mt(n, seed=seed)
        r = run_sync(w, name, max_iterations=200)
        if r.converged:
            assert not w.check_paths(r.paths)
        else:   # a timeout is reported, and even then no task is held twice
            assert r.iterations == 200
        assert not w.check_paths(r.paths, complete=False)


def test_shipped_checkpoints_exist():
    for f in ("lstm.npz", "nam.npz"):
        assert (CHECKPOINT_DIR / f).is_file(), f


def test_robot_machine_carries_memory_per_robot():
    w = generate_mt(3, seed=4)
    m = RobotMachine(get("learned-lstm"), robot_view(w, 1))
    assert m.state.memory_h.shape[:2] == (1, w.n_tasks) and not m.state.memory_h.any()
    m.select()
    h1 = m.state.memory_h.copy()
    m.select()
    assert h1.any() and not np.array_equal(h1, m.state.memory_h)     # memory moves on each select
    msg = json.loads(json.dumps(m.outgoing()))
    assert set(msg["fields"]) == {"y", "z", "s", "pos", "bundle"}      # CBBA's and the team context


@pytest.mark.parametrize("algorithm", ["learned-lstm", "learned-owners"])
def test_execution_path_does_not_import_torch(algorithm):
    code = ("import sys, swarm; from swarm.world import generate_mt;"
            f"r = swarm.solve(generate_mt(5, seed=0), algorithm={algorithm!r}, max_iterations=100);"
            "import swarm.algorithms.learned; print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_evaluate_without_optima_says_so_and_draws_no_empty_figure(tmp_path, capsys):
    import warnings
    from swarm.cli import main
    out = tmp_path / "out"
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)      # numpy's "Mean of empty slice"
        rc = main(["evaluate", "--sizes", "5", "--worlds", "2", "-j", "1", "--cache", str(tmp_path / "none"),
                   "-q", "--algorithms", "cbba", "--out", str(out)])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "percent_optimality.png not drawn" in printed and "--solve-missing" in printed
    assert f"wrote {out}/" in printed
    assert not (out / "percent_optimality.png").exists() and (out / "iterations.png").stat().st_size > 0


def test_evaluate_pairs_algorithms_and_keeps_unproved_optima_out(tmp_path):
    """``swarm evaluate`` end to end on 4 worlds: every algorithm on the same worlds, percent
    optimality only where the optimum is proven, percent of the bound wherever a bound is
    known (a certified lower bound of it), paired tests against every baseline."""
    import csv
    from swarm.cli import main
    from swarm.learn import data
    cache, out = tmp_path / "cache", tmp_path / "out"
    ws = data.valid_set(5, 4)
    data.precompute(ws, cache, progress=False)
    # pretend the MILP of world 3 stopped at a time limit with a bound 10 % below its cost
    path = cache / f"{ws.name}.jsonl"
    recs = sorted((json.loads(line) for line in path.read_text().splitlines()), key=lambda r: r["k"])
    assert [r["k"] for r in recs] == [0, 1, 2, 3]
    assert all(r["status"] == "optimal" and r["lower_bound"] == r["cost"] for r in recs)
    recs[3].update(status="time_limit", lower_bound=0.9 * recs[3]["cost"])
    path.write_text("".join(json.dumps(r) + "\n" for r in recs))
    rc = main(["evaluate", "--sizes", "5", "--worlds", "4", "-j", "1", "--cache", str(cache), "-q",
               "--algorithms", "cbba", "learned-reference", "--baselines", "cbba", "learned-reference",
               "--out", str(out)])
    assert rc == 0
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert len(rows) == 8 and {r["algorithm"] for r in rows} == {"cbba", "learned-reference"}
    for r in rows:
        pct, lb = float(r["percent_optimality"]), float(r["percent_of_bound"])
        if r["world"] == "3":
            assert np.isnan(pct) and 0 < lb < 100
        else:
            assert pct == pytest.approx(lb) and 0 < pct <= 100 + 1e-9
    summary = json.loads((out / "summary.json").read_text())
    by = {s["algorithm"]: s for s in summary}
    assert by["cbba"]["worlds_with_optimum"] == 3 and by["cbba"]["worlds_with_bound"] == 4
    ref = by["learned-reference"]
    assert set(ref["vs"]) == {"cbba"} and ref["paired_pct"] == 3 and ref["paired_pct_lb"] == 4
    assert ref["wilcoxon_p_cost"] == ref["vs"]["cbba"]["wilcoxon_p_cost"]
    assert set(by["cbba"]["vs"]) == {"learned-reference"}
    for name in ("summary.md", "percent_optimality.png", "iterations.png"):
        assert (out / name).stat().st_size > 0
    # --merge re-reads results.csv: the same summary; a world present twice is an error
    assert main(["evaluate", "--merge", str(out), "--baselines", "cbba", "learned-reference",
                 "--out", str(tmp_path / "merged"), "-q"]) == 0
    assert json.loads((tmp_path / "merged" / "summary.json").read_text()) == summary
    assert main(["evaluate", "--merge", str(out), str(out), "--out", str(tmp_path / "m2"), "-q"]) == 2
    # --graph: the same robots on a ring, the same optima; not merged with the complete graph
    assert main(["evaluate", "--sizes", "5", "--worlds", "4", "-j", "1", "--cache", str(cache), "-q",
                 "--algorithms", "cbba", "--graph", "ring", "--out", str(tmp_path / "ring")]) == 0
    ring = list(csv.DictReader(open(tmp_path / "ring" / "results.csv")))
    assert {r["graph"] for r in ring} == {"ring"} and {r["graph"] for r in rows} == {"complete"}
    assert [r["optimal_cost"] for r in ring] == [r["optimal_cost"] for r in rows if r["algorithm"] == "cbba"]
    from swarm.learn.evaluate import on_graph
    assert on_graph(ws, 2, "ring").neighbours(0) == (1, 4) and on_graph(ws, 2, "complete").is_complete_graph
    assert main(["evaluate", "--merge", str(out), str(tmp_path / "ring"), "--out", str(tmp_path / "m3"), "-q"]) == 2
    # a baseline that is not evaluated is a clear error before any world is run
    assert main(["evaluate", "--sizes", "5", "--worlds", "4", "--cache", str(cache), "-q",
                 "--algorithms", "cbba", "--baselines", "learned-nam", "--out", str(tmp_path / "o2")]) == 2
    assert not (tmp_path / "o2").exists()


def test_choice_policy_starts_at_the_reference_and_trains(tmp_path):
    """The choice policy with its zero-initialised head over the thesis' local features runs
    exactly the reference bidder, both in PPO's evaluation and in the robots' bidder (whole
    runs, 8 worlds); one that reads the team context takes nothing in the first iteration; a tiny PPO
    run of the choice policy completes and its checkpoint loads with its head settings."""
    pytest.importorskip("torch")
    from swarm.learn import ppo
    from swarm.learn.models import Actor
    from swarm.algorithms.learned_features import LOCAL_FEATURES
    actor = Actor("lstm", hidden=8, seed=2, anneal=5, policy="choice", n_features=LOCAL_FEATURES)
    actor.save_npz(tmp_path / "c0.npz")
    args = ppo.Args(policy="choice", anneal=5, fill=False)
    for seed in range(8):
        w = generate_mt(5, seed=100 + seed)
        ep = ppo.run_episode(w, None, ppo.numpy_policy("lstm", actor.numpy_params(), 5, "choice"), args,
                             0.0, None, 100, record=False)
        ref = ppo.run_episode(w, None, ppo.teacher_policy(5), replace(args, policy="bid"), 0.0, None, 100,
                              record=False)
        mine = run_sync(w, "learned-lstm", params={"checkpoint": str(tmp_path / "c0.npz")})
        base = run_sync(w, "learned-reference", params={"anneal": 5})
        assert ep.converged and ep.iterations == ref.iterations == mine.iterations == base.iterations
        assert ep.cost == pytest.approx(ref.cost) and mine.paths == base.paths
        assert mine.cost == pytest.approx(ep.cost)
    team = Actor("lstm", hidden=8, seed=2, anneal=5, policy="choice")
    team.save_npz(tmp_path / "c1.npz")
    r = run_sync(generate_mt(5, seed=100), "learned-lstm", params={"checkpoint": str(tmp_path / "c1.npz")},
                 record_history=True)
    assert r.converged and not any(r.history[0]) and any(r.history[1])
    out = tmp_path / "runs"
    ppo.train(ppo.Args(name="tinyc", arch="nam", hidden=4, policy="choice", runs=str(out), imitation_rounds=0,
                       train_sizes="5", cache=str(tmp_path / "cache"), train_worlds=3, dev_worlds=2, max_iterations=12,
                       eval_max_iterations=12, updates=2, episodes_per_update=2, minibatches=1,
                       update_epochs=1, eval_every=1, progress=False))
    arch, _, cfg = nets.load_npz(out / "tinyc" / "best.npz")
    assert arch == "nam" and cfg["policy"] == "choice" and cfg["anneal"] == ppo.Args().anneal
    hist = json.loads((out / "tinyc" / "history.json").read_text())
    assert hist["update"] == 2 and len(hist["train"]) > 0
    assert all(np.isfinite(t["pg_loss"]) for t in hist["train"])


def test_recheck_repairs_a_cached_optimum_that_is_not_one(tmp_path):
    """A cache record that claims "optimal" for a worse allocation (HiGHS's start solution
    handed back as optimal) is found and rewritten by ``swarm.learn.data.recheck``; the others stay."""
    from swarm.learn import data
    ws = data.valid_set(5, 3)
    good = data.precompute(ws, tmp_path, progress=False)
    w = ws.world(1)
    worse = run_sync(w, "cbba").paths
    assert w.team_cost(worse) > good[1]["cost"] + 1e-6
    path = tmp_path / f"{ws.name}.jsonl"
    recs = sorted((json.loads(line) for line in path.read_text().splitlines()), key=lambda r: r["k"])
    recs[1].update(paths=[list(p) for p in worse], cost=w.team_cost(worse))
    path.write_text("".join(json.dumps(r) + "\n" for r in recs))
    changes = data.recheck(ws, tmp_path, progress=False)
    assert [c["k"] for c in changes] == [1]
    fixed = data.load_optima(ws, tmp_path)
    assert {k: r["cost"] for k, r in fixed.items()} == pytest.approx({k: r["cost"] for k, r in good.items()})
    assert data.recheck(ws, tmp_path, progress=False) == []


def test_bad_training_arguments_fail_before_any_work(tmp_path, capsys):
    from swarm.cli import main
    for argv, what in ((["--policy", "foo"], "--policy"), (["--updates", "0"], "--updates"),
                       (["--arch", "mlp"], "--arch"), (["--policy", "choice", "--bc-rounds", "1"], "--bc-rounds"),
                       (["--executor", "dask"], "--executor"), (["--address", "h:1"], "--address"),
                       (["--policy", "bid", "--imitation-rounds", "1"], "--imitation-rounds"), (["--train-sizes", "5,x"], "--train-sizes"),
                       (["--train-sizes", "1"], "--train-sizes"), (["--opening", "late"], "--opening")):
        assert main(["train", "--runs", str(tmp_path), "--cache", str(tmp_path / "c")] + argv) == 2
        assert what in capsys.readouterr().err
    assert not (tmp_path / "c").exists()          # nothing was solved


def test_team_context_is_the_best_teammate_insertion_from_their_messages(random_ckpt):
    """After one consensus each robot knows its teammates' starts and paths from their bid
    messages; M_ij is the least insertion cost over teammates that can still take task j,
    computed here by brute force from the true paths."""
    from swarm.algorithms.learned import team_context
    from swarm.algorithms.protocol import Inbox
    w = generate_mt(4, seed=11)
    alg, st = _state(w, random_ckpt)
    assert np.isinf(team_context(st)).all()                # nobody heard from yet
    st = alg.select(st)
    st = alg.consensus(st, Inbox(alg.outgoing(st), None))
    m = team_context(st)
    d_robot = st.d_robot
    for r in range(4):
        for j in range(w.n_tasks):
            best = np.inf
            for k in range(4):
                path = [int(t) for t in st.path[k, :st.length[k]]]
                if k == r or j in path or len(path) >= st.max_tasks:
                    continue
                for at in range(len(path) + 1):
                    new = path[:at] + [j] + path[at:]
                    cost = lambda p: (d_robot[k, p[0]] + sum(st.d_task[a, b] for a, b in zip(p, p[1:]))) if p else 0.0
                    best = min(best, cost(new) - cost(path))
            assert m[r, j] == pytest.approx(best), (r, j)
    x, _ = observe(st)
    saving = x[..., FEATURE_NAMES.index("team_saving")]
    assert ((saving >= -1) & (saving <= 1)).all() and np.isfinite(x).all()


def test_forged_team_fields_are_ignored_not_fatal(random_ckpt):
    """A bid message whose start is NaN or whose path names unknown tasks, repeats one, or
    has a gap leaves the receiver's team context as it was; it never raises."""
    from swarm.algorithms.learned import valid_team_fields
    T = 5
    pos = np.array([[0.0, 0.0], [np.nan, 1.0], [1.0, 2.0], [1.0, 2.0], [1.0, 2.0], [0.0, np.inf], [3.0, 3.0]])
    path = np.array([[0, 1, -1, -1, -1], [0, -1, -1, -1, -1], [0, 7, -1, -1, -1], [2, 2, -1, -1, -1],
                     [1, -1, 3, -1, -1], [0, -1, -1, -1, -1], [4, 3, 2, 1, 0]])
    assert valid_team_fields(pos, path, T, max_tasks=4).tolist() == [True, False, False, False, False,
                                                                     False, False]
    w = generate_mt(3, seed=2)
    m = RobotMachine(get("learned-lstm"), robot_view(w, 0, params={**params_for(w), "checkpoint": str(random_ckpt)}))
    m.select()
    before = m.state.team_pos.copy()
    msg = json.loads(json.dumps(m.outgoing()))
    msg["sender"], msg["fields"]["pos"] = 1, [float("nan"), 0.0]
    msg["fields"]["bundle"] = [10 ** 9] + [-1] * (w.max_tasks - 1)
    m.consensus({1: msg})
    assert np.array_equal(m.state.team_pos, before, equal_nan=True)
    m.select()                                              # and the robot still bids


@pytest.mark.slow
def test_imitation_of_the_optimum_over_mixed_sizes(tmp_path):
    """The imitation phase (choice policy) on 3- and 4-robot worlds: its cross-entropy is
    finite and falls below the uniform choice's, the dev figures come per size, and the
    checkpoint reads the team-context columns."""
    pytest.importorskip("torch")
    from swarm.learn import ppo
    args = ppo.Args(name="im", arch="nam", hidden=8, policy="choice", anneal=4, runs=str(tmp_path / "runs"),
                    cache=str(tmp_path / "cache"), train_sizes="3,4", train_worlds=6, dev_worlds=3,
                    max_iterations=20, eval_max_iterations=30, imitation_rounds=2, imitation_episodes=12,
                    imitation_epochs=3, updates=1, episodes_per_update=3, minibatches=1, update_epochs=1,
                    progress=False)
    hist = ppo.train(args)
    losses = [r["loss"] for r in hist["imitation"]]
    assert len(losses) == 2 and all(np.isfinite(losses))
    assert set(hist["eval"][-1]["sizes"]) == {"3", "4"}
    assert [e["update"] for e in hist["eval"]] == [-1, 0, 1]
    arch, p, cfg = nets.load_npz(tmp_path / "runs" / "im" / "best.npz")
    assert nets.n_inputs(p) == N_FEATURES and cfg["policy"] == "choice"
    r = run_sync(generate_mt(4, seed=3), "learned-nam", params={"checkpoint": str(tmp_path / "runs" / "im" / "best.npz")},
                 max_iterations=100)
    assert r.converged


def test_imitation_loss_prefers_the_optimum_owner():
    torch = pytest.importorskip("torch")
    from swarm.learn.ppo import imitation_loss
    live = torch.tensor([[True, True, True, False]])
    target = torch.tensor([[False, True, False, True]])        # a target that is not live does not count
    good = imitation_loss(torch.tensor([[0.0, 5.0, 0.0, 0.0]]), target, live)
    bad = imitation_loss(torch.tensor([[5.0, 0.0, 0.0, 9.0]]), target, live)
    assert float(good) < 0.02 < float(bad)
    assert float(imitation_loss(torch.zeros(1, 4), torch.zeros(1, 4, dtype=torch.bool), live)) == 0.0


def test_a_settled_bidder_fills_its_bundle_in_one_iteration(tmp_path):
    """With ``fill`` a robot past the settling iteration adds capped greedy insertions until
    its bundle is full or nothing is left it would win, in one iteration; the run stays
    conflict-free and needs fewer iterations than adding one task per iteration."""
    from swarm.algorithms.learned import fill_settled
    from swarm.algorithms.learned_features import LOCAL_FEATURES
    from swarm.algorithms.learned import LearnedNAM
    params = nets.init_params("nam", LOCAL_FEATURES, 8, np.random.default_rng(0))
    for fill in (False, True):
        nets.save_npz(tmp_path / f"f{fill}.npz", "nam", params,
                      {"hidden": 8, "n_features": LOCAL_FEATURES, "anneal": 1, "policy": "choice", "fill": fill})
    w = generate_mt(5, seed=21)
    alg = LearnedNAM(checkpoint=tmp_path / "fTrue.npz")
    st = alg.init(team_view(w, params_for(w)))
    filled = fill_settled(replace(st, round=np.full_like(st.round, 1)), anneal=1)
    assert (filled.length == np.minimum(st.max_tasks, w.n_tasks)).any() and filled.length.max() > 1
    runs = {fill: run_sync(w, "learned-nam", params={"checkpoint": str(tmp_path / f"f{fill}.npz")})
            for fill in (False, True)}
    for r in runs.values():
        assert r.converged and not w.check_paths(r.paths)
    assert runs[True].iterations < runs[False].iterations


def test_uncapped_runs_the_thesis_form_and_rejects_a_non_boolean():
    """``uncapped`` keeps the learned choice at every iteration (no settling, no fill): on a
    world where the shipped bidder settles, the uncapped run differs; a string is refused."""
    w = generate_mt(5, seed=8)
    shipped = run_sync(w, "learned-hybrid", max_iterations=200)
    thesis = run_sync(w, "learned-hybrid", params={**params_for(w), "uncapped": True}, max_iterations=200)
    assert shipped.converged and not w.check_paths(shipped.paths)
    if thesis.converged:
        assert not w.check_paths(thesis.paths)
    assert thesis.iterations != shipped.iterations or thesis.paths != shipped.paths
    with pytest.raises(ValueError, match="uncapped"):
        run_sync(w, "learned-hybrid", params={**params_for(w), "uncapped": "yes"})


@pytest.mark.slow
def test_an_interrupted_imitation_resumes_to_the_same_weights(tmp_path, monkeypatch):
    """Killed after its first imitation round, a run resumed by the same command rebuilds
    that round's data from the saved rollout weights and ends with exactly the weights of an
    uninterrupted run."""
    pytest.importorskip("torch")
    from swarm.learn import ppo
    base = dict(arch="nam", hidden=4, policy="choice", anneal=3, cache=str(tmp_path / "cache"), train_sizes="3",
                train_worlds=5, dev_worlds=2, max_iterations=15, eval_max_iterations=20, imitation_rounds=2,
                imitation_episodes=4, imitation_epochs=2, updates=1, episodes_per_update=2, group_size=2,
                minibatches=1, update_epochs=1, progress=False)
    ppo.train(ppo.Args(name="whole", runs=str(tmp_path / "a"), **base))
    real, calls = ppo.evaluate_sizes, []

    def dies_in_round_two(*a, **k):
        calls.append(1)
        if len(calls) == 4:          # reference, CBBA, round 1, then round 2's evaluation
            raise KeyboardInterrupt
        return real(*a, **k)
    monkeypatch.setattr(ppo, "evaluate_sizes", dies_in_round_two)
    with pytest.raises(KeyboardInterrupt):
        ppo.train(ppo.Args(name="cut", runs=str(tmp_path / "b"), **base))
    monkeypatch.setattr(ppo, "evaluate_sizes", real)
    hist = ppo.train(ppo.Args(name="cut", runs=str(tmp_path / "b"), **base))
    assert len(hist["imitation"]) == 2 and hist["update"] == 1
    _, whole, _ = nets.load_npz(tmp_path / "a" / "whole" / "last.npz")
    _, cut, _ = nets.load_npz(tmp_path / "b" / "cut" / "last.npz")
    assert whole.keys() == cut.keys() and all(np.array_equal(whole[k], cut[k]) for k in whole)


def test_a_scenario_with_a_non_boolean_uncapped_is_one_line(tmp_path, capsys):
    from swarm.cli import main
    path = tmp_path / "bad.toml"
    path.write_text('[run]\nname = "bad"\nmode = "sync"\n\n[world]\nvariant = "mt"\nrobots = 3\nmax_tasks = 4\n\n'
                    '[algorithm]\nname = "learned-lstm"\nuncapped = "yes"\n')
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "[algorithm] uncapped" in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_a_crashed_teammate_leaves_the_team_context(random_ckpt):
    """Once a robot learns that a teammate crashed, that teammate's start and bundle are
    dropped: the team context is what the survivors alone could do."""
    from swarm.algorithms.learned import team_context
    from swarm.algorithms.protocol import Inbox
    w = generate_mt(4, seed=5)
    alg, st = _state(w, random_ckpt)
    st = alg.select(st)
    st = alg.consensus(st, Inbox(alg.outgoing(st), None))
    assert not np.isnan(st.team_pos[0, 3]).any()
    after = alg.forget(st, [3])
    assert np.isnan(after.team_pos[:, 3]).all() and (after.team_bundle[:, 3] == -1).all()
    survivors = replace(st, team_pos=st.team_pos.copy())
    survivors.team_pos[:, 3] = np.nan
    assert np.array_equal(team_context(after)[:3], team_context(replace(survivors, y=after.y, z=after.z))[:3])


def test_the_team_context_adds_the_same_bytes_to_a_frame_whatever_the_team_size():
    """A learned bidder's frame is CBBA's plus the start and an L_t-wide bundle: what it adds
    does not grow with the number of tasks or robots (no design ships the world)."""
    from swarm import wire

    def frame(algorithm, w):
        m = RobotMachine(get(algorithm), robot_view(w, 0))
        m.select()
        return len(wire.encode_bids(m.outgoing("run"), 0))

    rng = np.random.default_rng(0)
    added = set()
    for n in (5, 20):
        w = World(rng.uniform(0, 50, (n, 2)), rng.uniform(0, 50, (4 * n, 2)), variant="mt", max_tasks=4)
        added.add(frame("learned-nam", w) - frame("cbba", w))
    assert len(added) == 1 and 16 + 8 * 4 <= added.pop() <= 16 + 8 * 4 + 64


def test_the_reference_bid_stays_positive_and_ordered_beyond_its_knee():
    d = np.linspace(0.0, 40.0, 4001)
    b = nets.reference_bid(d)
    below = d <= nets.REF_KNEE
    assert np.array_equal(b[below], nets.K_REF - d[below])      # the thesis-size worlds: unchanged
    assert (b > 0).all() and (np.diff(b) < 0).all()
    assert nets.reference_bid(np.array([nets.REF_KNEE + 1e-12]))[0] == pytest.approx(1.0)


@pytest.mark.parametrize("world", [
    # tasks close together, far from the robots: Delta D / S above K_REF for every robot
    World(robots=[[13.15, 14.36], [14.26, 7.62]], tasks=[[8.97, 4.50], [8.21, 4.69]], variant="mt", max_tasks=3),
    World(robots=[[0, 0], [5, 5]], tasks=[[2, 2]] * 4, variant="mt", max_tasks=2),     # one spot, S = 0
])
@pytest.mark.parametrize("algorithm", ["learned-reference", "learned-nam", "learned-lstm", "learned-st",
                                       "learned-hybrid"])
def test_learned_bidders_allocate_tasks_that_lie_far_from_every_robot(world, algorithm):
    r = run_sync(world, algorithm, max_iterations=200)
    assert r.converged
    assert sorted(j for p in r.paths for j in p) == list(range(world.n_tasks))


def test_a_reference_opening_takes_the_greedy_pick_before_any_teammate_is_heard(tmp_path):
    """A team-context choice bidder with ``opening`` "reference" adds the reference's greedy
    task in the first iteration (with "wait" it adds nothing there: the test above); the
    setting travels in the checkpoint, and the robots' bidder and PPO's evaluation run it alike."""
    pytest.importorskip("torch")
    from swarm.learn import ppo
    from swarm.learn.models import Actor
    w = generate_mt(5, seed=100)
    Actor("lstm", hidden=8, seed=2, anneal=5, policy="choice", opening="reference").save_npz(tmp_path / "r.npz")
    _, p, cfg = nets.load_npz(tmp_path / "r.npz")
    assert nets.head_settings(cfg)["opening"] == "reference"
    r = run_sync(w, "learned-lstm", params={"checkpoint": str(tmp_path / "r.npz")}, record_history=True)
    greedy = run_sync(w, "learned-reference", params={"anneal": 5}, record_history=True)
    assert r.converged and r.history[0] == greedy.history[0] and any(r.history[0])
    args = ppo.Args(policy="choice", anneal=5, fill=False, opening="reference")
    ep = ppo.run_episode(w, None, ppo.numpy_policy("lstm", p, 5, "choice", opening="reference"), args,
                         0.0, None, 100, record=False)
    assert ep.converged and ep.iterations == r.iterations and ep.cost == pytest.approx(r.cost)
    with pytest.raises(ValueError, match="opening"):
        ppo.check_args(ppo.Args(opening="late"))
