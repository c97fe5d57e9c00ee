"""The run folder's files: a checkpoint writes only the replay's new episodes (chunks under replay/),
a wrapped ring buffer round-trips exactly, and an unreadable checkpoint.pt falls back to the previous one."""

from pathlib import Path

import numpy as np
import pytest
import torch

import data.io
from control.agents import AgentConfigError, Episode, EpisodeReplay, HERConfig
from tests.control.agents.toy_run import build

T = 5


def _replay(capacity_episodes: int) -> EpisodeReplay:
    return EpisodeReplay(HERConfig(capacity_transitions=capacity_episodes * T, info_keys=("detected",)), T, 3, 2, 2,
                         (8, 8, 3), batch_size=1)


def _episode(rng) -> Episode:
    n = int(rng.integers(1, T + 1))
    return Episode(obs=rng.normal(size=(n + 1, 3)).astype(np.float32), achieved_goal=rng.normal(size=(n + 1, 2)).astype(np.float32),
                   desired_goal=rng.normal(size=(n, 2)).astype(np.float32), action=rng.normal(size=(n, 2)).astype(np.float32),
                   info={"detected": rng.integers(0, 2, n).astype(np.float32)},
                   image=rng.integers(0, 256, (n + 1, 8, 8, 3), dtype=np.uint8))


def _trainer(run: Path, capacity_episodes: int):
    t = build(run, epochs=100, cycles=1)
    t.replay = _replay(capacity_episodes)
    return t


def _fill_and_save(t, n: int, rng) -> None:
    for _ in range(n):
        t.replay.add(_episode(rng))
    t.epoch += 1
    t.env_steps += n
    t.save()


def _resumed(run: Path, capacity_episodes: int):
    t = _trainer(run, capacity_episodes)
    assert t.resume()
    return t


def _same_replay(a: EpisodeReplay, b: EpisodeReplay) -> None:
    sa, sb = a.state(), b.state()
    assert sa.keys() == sb.keys()
    for k in sa:
        np.testing.assert_array_equal(sa[k], sb[k], err_msg=k)


@pytest.fixture
def written(monkeypatch):
    """(file name, bytes) of every file written through data.io."""
    log = []
    original = data.io.replace_atomically

    def recording(path, write, *args, **kwargs):  # keep_previous and whatever else it takes
        original(path, write, *args, **kwargs)
        log.append((Path(path).name, Path(path).stat().st_size))

    monkeypatch.setattr(data.io, "replace_atomically", recording)
    return log


def _replay_bytes(log) -> int:
    return sum(size for name, size in log if not name.startswith("checkpoint"))


def test_a_checkpoint_writes_the_new_episodes_not_the_whole_replay(tmp_path, written):
    rng = np.random.default_rng(0)
    t = _trainer(tmp_path, capacity_episodes=2000)
    per_episode = t.replay.memory_bytes() / t.replay.capacity
    sizes = []
    for n in (100, 100, 300):
        written.clear()
        _fill_and_save(t, n, rng)
        sizes.append(_replay_bytes(written))
    whole = t.replay.memory_bytes()
    for n, size in zip((100, 100, 300), sizes):
        assert n * per_episode <= size <= 1.05 * n * per_episode + 20_000, (n, size, whole)
    assert sizes[1] < whole / 10  # the old scheme wrote the whole replay every time
    assert 2.7 < sizes[2] / sizes[1] < 3.3  # proportional to the new episodes
    _same_replay(t.replay, _resumed(tmp_path, 2000).replay)


def test_a_wrapped_replay_round_trips_exactly_and_superseded_chunks_go(tmp_path, written):
    """Capacity 10: increments that wrap, fill more than the remaining slots, refill everything, and none."""
    rng = np.random.default_rng(1)
    t = _trainer(tmp_path, capacity_episodes=10)
    per_episode = t.replay.memory_bytes() / t.replay.capacity
    for n in (4, 3, 5, 7, 0, 10, 12, 1, 9, 2):
        written.clear()
        _fill_and_save(t, n, rng)
        assert _replay_bytes(written) <= min(n, 10) * per_episode * 1.05 + 25_000, n  # only what changed
        resumed = _resumed(tmp_path, 10)
        _same_replay(t.replay, resumed.replay)
        assert resumed.epoch == t.epoch
        # on disk: only the chunks the two checkpoints name
        names = {p.name for p in (tmp_path / "replay").iterdir()}
        named = set()
        for ck in ("checkpoint.pt", "checkpoint.prev.pt")[: 1 if t.epoch == 1 else 2]:
            index = torch.load(tmp_path / ck, weights_only=True)["replay_index"]
            named |= {c["file"] for c in index["chunks"]}
        assert names == named
        index = torch.load(tmp_path / "checkpoint.pt", weights_only=True)["replay_index"]
        live = sum(hi - lo for c in index["chunks"] for lo, hi in c["live"])
        assert live == t.replay.n_episodes  # no chunk is read for slots a later one overwrote
    assert not (tmp_path / "replay.pt").exists()


def test_a_kill_between_the_chunks_and_the_checkpoint_resumes_to_the_previous_replay(tmp_path):
    """The chunks of epoch 3 are written, checkpoint.pt is not: the resumed replay is epoch 2's, and
    the orphans are neither loaded nor kept."""
    rng = np.random.default_rng(2)
    t = _trainer(tmp_path, capacity_episodes=10)
    _fill_and_save(t, 6, rng)
    _fill_and_save(t, 6, rng)
    at_2 = {k: v.copy() for k, v in t.replay.state().items()}

    class Killed(Exception):
        pass

    def kill(name, epoch):
        if name == "replay_saved":
            raise Killed

    t.on_event = kill
    before = set((tmp_path / "replay").iterdir())
    with pytest.raises(Killed):
        _fill_and_save(t, 7, rng)
    orphans = set((tmp_path / "replay").iterdir()) - before
    assert orphans  # the chunks of epoch 3 were written
    r = _resumed(tmp_path, 10)
    assert r.epoch == 2
    for k, v in r.replay.state().items():
        np.testing.assert_array_equal(v, at_2[k], err_msg=k)
    _fill_and_save(r, 3, rng)  # other slots than the orphans: they go
    assert not orphans & set((tmp_path / "replay").iterdir())
    _same_replay(r.replay, _resumed(tmp_path, 10).replay)


def test_an_unreadable_checkpoint_falls_back_to_the_previous_one_with_its_replay(tmp_path, capsys):
    rng = np.random.default_rng(3)
    t = _trainer(tmp_path, capacity_episodes=10)
    _fill_and_save(t, 6, rng)
    at_1 = {k: v.copy() for k, v in t.replay.state().items()}
    _fill_and_save(t, 6, rng)  # wraps: overwrites slots of epoch 1's chunk
    ck = tmp_path / "checkpoint.pt"
    ck.write_bytes(ck.read_bytes()[: ck.stat().st_size // 2])
    capsys.readouterr()
    r = _resumed(tmp_path, 10)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(ck) in err[0] and "checkpoint.prev.pt" in err[0], err
    assert r.epoch == 1
    for k, v in r.replay.state().items():
        np.testing.assert_array_equal(v, at_1[k], err_msg=k)
    # the fallback stays: the next checkpoint does not rotate the unreadable file over it
    _fill_and_save(r, 2, rng)
    assert torch.load(tmp_path / "checkpoint.prev.pt", weights_only=True)["epoch"] == 1
    assert _resumed(tmp_path, 10).epoch == 2
    # no good checkpoint left: the one-line error about checkpoint.pt
    for p in (ck, tmp_path / "checkpoint.prev.pt"):
        p.write_bytes(b"garbage")
    with pytest.raises(AgentConfigError, match="not a readable RL checkpoint") as e:
        _resumed(tmp_path, 10)
    assert str(ck) in str(e.value) and "\n" not in str(e.value)


def test_an_unreadable_chunk_is_one_line_and_an_empty_replay(tmp_path):
    rng = np.random.default_rng(4)
    t = _trainer(tmp_path, capacity_episodes=10)
    _fill_and_save(t, 4, rng)
    _fill_and_save(t, 4, rng)
    chunk = sorted((tmp_path / "replay").iterdir())[-1]
    chunk.write_bytes(chunk.read_bytes()[:100])
    lines = []
    r = _trainer(tmp_path, 10)
    r.log = lines.append
    assert r.resume() and r.epoch == 2
    assert len(lines) == 2 and f"replay chunk {chunk} is unreadable" in lines[0] and "empty replay" in lines[0]
    _same_replay(r.replay, _replay(10))
    _fill_and_save(r, 3, rng)  # the next checkpoint writes the replay it has, whole
    _same_replay(r.replay, _resumed(tmp_path, 10).replay)


def test_an_old_style_replay_pt_is_read_and_then_replaced_by_chunks(tmp_path):
    """A run checkpointed before the chunked replay (checkpoint without replay_index, replay.pt)."""
    rng = np.random.default_rng(5)
    t = _trainer(tmp_path, capacity_episodes=10)
    _fill_and_save(t, 7, rng)
    ck = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    del ck["replay_index"]
    torch.save(ck, tmp_path / "checkpoint.pt")
    torch.save({"epoch": 1, "replay": {k: torch.from_numpy(v.copy()) for k, v in t.replay.state().items()}},
               tmp_path / "replay.pt")
    for p in (tmp_path / "replay").iterdir():
        p.unlink()
    (tmp_path / "checkpoint.prev.pt").unlink(missing_ok=True)
    r = _resumed(tmp_path, 10)
    _same_replay(t.replay, r.replay)
    _fill_and_save(r, 2, rng)
    assert (tmp_path / "replay.pt").exists()  # checkpoint.prev.pt (the old-style one) still reads it
    _same_replay(r.replay, _resumed(tmp_path, 10).replay)
    _fill_and_save(r, 2, rng)
    assert not (tmp_path / "replay.pt").exists()
    _same_replay(r.replay, _resumed(tmp_path, 10).replay)
