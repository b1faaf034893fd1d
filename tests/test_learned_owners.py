"""The owner-predicting bidder (``learned-owners``) and its training (``swarm train-owners``)."""

from __future__ import annotations

import numpy as np
import pytest

from swarm.algorithms import get, owner_net
from swarm.algorithms.learned import CHECKPOINT_DIR
from swarm.algorithms.learned_nets import load_npz
from swarm.algorithms.learned_owners import PREDICTIONS, believed_owners
from swarm.algorithms.protocol import RobotMachine
from swarm.engine import run_sync
from swarm.views import params_for, robot_view, team_view
from swarm.world import generate_mt


def random_params(hidden=16, layers=2, seed=0):
    p = owner_net.init_params(hidden, layers, np.random.default_rng(seed))
    rng = np.random.default_rng(seed + 1)
    return {k: v + 0.1 * rng.normal(size=v.shape) for k, v in p.items()}   # biases and gains matter too


def test_torch_and_numpy_give_the_same_owner_logits_and_padding_changes_nothing():
    torch = pytest.importorskip("torch")
    from swarm.learn.models import TORCH
    p = random_params()
    rng = np.random.default_rng(2)
    starts, tasks = rng.normal(size=(2, 6, 2)), rng.normal(size=(2, 9, 2))
    rmask, tmask = np.ones((2, 6)), np.ones((2, 9))
    rmask[1, 4:], tmask[1, 7:] = 0.0, 0.0                      # world 1: 4 robots, 7 tasks, padded
    z_np = owner_net.owner_logits(p, starts, tasks, rmask, tmask)
    with torch.no_grad():
        z_t = owner_net.owner_logits({k: torch.tensor(v) for k, v in p.items()}, *map(torch.tensor, (starts, tasks, rmask, tmask)),
                                     TORCH)
        z_32 = owner_net.owner_logits({k: torch.tensor(v, dtype=torch.float32) for k, v in p.items()},
                                      *(torch.tensor(a, dtype=torch.float32) for a in (starts, tasks, rmask, tmask)), TORCH)
    assert np.allclose(z_np, z_t.numpy(), atol=1e-9)
    assert np.allclose(z_np, z_32.numpy(), atol=1e-4)
    alone = owner_net.owner_logits(p, starts[1, :4], tasks[1, :7], np.ones(4), np.ones(7))
    assert np.allclose(z_np[1, :7, :4], alone, atol=1e-9)     # the padded world equals the world alone
    lp = owner_net.log_owner(p, starts, tasks, rmask, tmask)
    assert np.allclose(np.exp(lp).sum(-1), 1.0) and np.exp(lp[1, :, 4:]).max() < 1e-30


def test_the_prediction_follows_the_robots_not_their_order():
    p = random_params()
    rng = np.random.default_rng(3)
    starts, tasks = rng.normal(size=(5, 2)), rng.normal(size=(8, 2))
    order = np.array([3, 0, 4, 1, 2])
    a = owner_net.log_owner(p, starts, tasks, np.ones(5), np.ones(8))
    b = owner_net.log_owner(p, starts[order], tasks, np.ones(5), np.ones(8))
    assert np.allclose(a[:, order], b, atol=1e-9)


def test_a_robot_predicts_over_the_starts_it_has_heard_only():
    """Before any message a robot knows its own start alone; after the first consensus on a
    ring, its own and its two neighbours'; never a start it was not sent."""
    w = generate_mt(6, seed=1, graph="ring")
    m = RobotMachine(get("learned-owners"), robot_view(w, 2))
    _, p, _ = load_npz(CHECKPOINT_DIR / "owners.npz")
    assert np.allclose(believed_owners(m.state, p), 0.0)        # alone: p(owner = me) = 1
    team = get("learned-owners")
    state = team.init(team_view(w, params_for(w)))
    from swarm.algorithms.protocol import Inbox
    state = team.consensus(team.select(state), Inbox(team.outgoing(state), w.adjacency.astype(bool)))
    known = np.isfinite(state.team_pos[2]).all(axis=1)
    assert set(np.flatnonzero(known)) <= {1, 2, 3}
    starts, tasks = owner_net.tokens(np.asarray(w.robots)[sorted({1, 2, 3} | set(np.flatnonzero(known)))], w.tasks)
    lp = owner_net.log_owner(p, starts, tasks, np.ones(len(starts)), np.ones(len(tasks)))
    mine = list(sorted({1, 2, 3} | set(np.flatnonzero(known)))).index(2)
    assert np.allclose(believed_owners(state, p)[2], lp[:, mine])


def test_the_memoised_prediction_is_the_network_and_follows_a_changed_start():
    w = generate_mt(8, seed=4)
    team = get("learned-owners")
    state = team.init(team_view(w, params_for(w)))
    state.team_pos[:] = np.asarray(w.robots, float)            # every start heard
    p = random_params()
    PREDICTIONS.clear()
    memo = believed_owners(state, p)
    assert len(PREDICTIONS) == 1                               # one known set, one network run
    assert np.array_equal(believed_owners(state, p), memo)
    PREDICTIONS.clear()
    assert np.array_equal(believed_owners(state, p), memo)     # bit for bit what the network gives
    state.team_pos[3, 5] += 1.0                                # robot 3 heard robot 5 elsewhere
    moved = believed_owners(state, p)
    assert not np.allclose(moved[3], memo[3]) and np.array_equal(moved[[0, 1, 2, 4]], memo[[0, 1, 2, 4]])
    assert np.array_equal(believed_owners(state, random_params(seed=7))[0],
                          believed_owners(state, random_params(seed=7))[0])
    assert not np.allclose(believed_owners(state, random_params(seed=7)), memo)   # another network


def test_the_raised_bid_gives_a_conflict_to_the_likelier_owner(tmp_path):
    """owner_bid 0 is the reference bid; the shipped raise changes allocations, and every one
    stays complete, conflict-free and converged."""
    from swarm.algorithms.learned_nets import save_npz
    arch, p, cfg = load_npz(CHECKPOINT_DIR / "owners.npz")
    assert cfg["owner_bid"] > 0
    flat = tmp_path / "flat.npz"
    save_npz(flat, arch, p, {k: v for k, v in cfg.items() if k != "arch"} | {"owner_bid": 0.0})
    differ = 0
    for seed in range(6):
        w = generate_mt(10, seed=seed)
        raised = run_sync(w, "learned-owners", max_iterations=100)
        reference = run_sync(w, "learned-owners", max_iterations=100, params={"checkpoint": str(flat)})
        for r in (raised, reference):
            assert r.converged and not w.check_paths(r.paths)
        differ += raised.paths != reference.paths
    assert differ >= 2


def test_the_shipped_owner_bidder_allocates_every_task_once_and_converges():
    for n, seed in ((5, 1), (10, 2), (20, 3)):
        w = generate_mt(n, seed=seed)
        r = run_sync(w, "learned-owners", max_iterations=100)
        assert r.converged and not w.check_paths(r.paths)


def test_another_kind_of_checkpoint_is_one_clear_error():
    w = generate_mt(4, seed=0)
    with pytest.raises(ValueError, match="owner-predictor checkpoint"):
        run_sync(w, "learned-owners", params={"checkpoint": str(CHECKPOINT_DIR / "lstm.npz")})


def _tiny(tmp_path, name):
    from swarm.learn.owners import Args
    return Args(name=name, runs=str(tmp_path / "runs"), cache=str(tmp_path / "cache"), train_sizes=(3, 4),
                train_worlds=(6,), dev_sizes=(3,), dev_worlds=3, epochs=3, batch=4, hidden=8, layers=1)


def test_an_interrupted_training_resumes_to_the_same_weights(tmp_path, monkeypatch):
    """Stopped after its first epoch, the run that the same command resumes ends with exactly
    the weights of an unbroken run; a run with other settings under that name is refused."""
    pytest.importorskip("torch")
    from dataclasses import replace
    from swarm.learn import owners
    hist = owners.train(_tiny(tmp_path, "whole"))
    assert len(hist["epochs"]) == 3 and "3" in hist["dev"]
    real, calls = owners.accuracy, []

    def dies_in_epoch_two(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*a, **k)
    monkeypatch.setattr(owners, "accuracy", dies_in_epoch_two)
    with pytest.raises(KeyboardInterrupt):
        owners.train(_tiny(tmp_path, "cut"))
    monkeypatch.setattr(owners, "accuracy", real)
    assert len(owners.train(replace(_tiny(tmp_path, "cut"), time_budget_h=1.0))["epochs"]) == 3
    _, whole, cw = load_npz(tmp_path / "runs" / "whole" / "owners.npz")
    _, cut, cc = load_npz(tmp_path / "runs" / "cut" / "owners.npz")
    assert whole.keys() == cut.keys() and all(np.array_equal(whole[k], cut[k]) for k in whole) and cw == cc
    with pytest.raises(ValueError, match="other settings"):
        owners.train(replace(_tiny(tmp_path, "cut"), lr=0.1))
    w = generate_mt(3, seed=9)
    r = run_sync(w, "learned-owners", params={"checkpoint": str(tmp_path / "runs" / "cut" / "owners.npz")})
    assert r.converged and not w.check_paths(r.paths)


@pytest.mark.parametrize("argv,what", [(["--train-worlds", "5", "6", "7", "8"], "--train-worlds"),
                                        (["--train-sizes", "1"], "--train-sizes"), (["--hidden", "6"], "--hidden"),
                                        (["--epochs", "0"], "--epochs"), (["--lr", "0"], "--lr"),
                                        (["--train-worlds", "x"], "--train-worlds")])
def test_bad_owner_training_arguments_are_one_line_before_any_work(argv, what, tmp_path, capsys):
    from swarm.cli import main
    try:
        code = main(["train-owners", "--runs", str(tmp_path), "--cache", str(tmp_path / "c")] + argv)
    except SystemExit as exc:          # argparse's own refusals
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and what in err[0] and "Traceback" not in err[0]
    assert not (tmp_path / "c").exists()



def test_the_symmetric_prediction_does_not_depend_on_the_worlds_orientation():
    p = random_params()
    rng = np.random.default_rng(4)
    starts, tasks = rng.normal(size=(4, 2)), rng.normal(size=(7, 2))
    plain = owner_net.log_owner_symmetric(p, starts, tasks)
    for g in owner_net.SYMMETRIES:
        assert np.allclose(owner_net.log_owner_symmetric(p, starts @ g.T, tasks @ g.T), plain, atol=1e-9)
    single = owner_net.log_owner(p, starts, tasks, np.ones(4), np.ones(7))
    assert not np.allclose(single, plain)        # a single orientation is not the average
