"""Atomic checkpoints, and resuming the driver to exactly an uninterrupted run's results."""

from __future__ import annotations


import jax
import numpy as np
import pytest

from ddpg_jax import checkpoint as ckpt
from ddpg_jax import driver, records, resume, slicing
from ddpg_jax.population import make_population
from ddpg_jax.train import make_train
from suite_configs import RUN


# 8 members in slices of 3 (the last padded), 3 chunks each: 9 chunks in all.
CONFIG = RUN.replace(members_per_slice=3)
SWEEP = {"ou_max_sigma": [0.3, 0.6], "critic_lr": [1e-3, 3e-3]}


# --------------------------------------------------------------------------- files
def test_write_atomic_keeps_the_old_file_when_a_write_fails(tmp_path):
    target = tmp_path / "f.txt"
    ckpt.write_atomic(target, lambda f: f.write("old"), mode="w")

    def broken(f):
        f.write("half of the new")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        ckpt.write_atomic(target, broken, mode="w")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["f.txt"]  # no temporary left


def test_json_is_standard_and_atomic_files_get_the_mode_of_any_other_file(tmp_path):
    import json
    import os

    ckpt.write_json_atomic(tmp_path / "t.json", {"first_chunk": float("nan"), "x": [float("inf"), 1.5], "n": 3})
    text = (tmp_path / "t.json").read_text()
    assert json.loads(text, parse_constant=lambda c: pytest.fail(f"non-standard JSON token {c}")) == {"first_chunk": None, "x": [None, 1.5], "n": 3}
    (tmp_path / "plain.txt").write_text("written the ordinary way")
    ckpt.save_checkpoint(tmp_path, {"a": np.zeros(2)}, {})
    modes = {p.name: oct(os.stat(p).st_mode & 0o777) for p in tmp_path.iterdir()}
    assert len(set(modes.values())) == 1, modes  # not 0600 for the atomic ones


def test_checkpoint_round_trip_ignores_partial_temporaries(tmp_path):
    arrays = {"state/00000": np.arange(5, dtype=np.uint32), "records/x": np.array([True, False])}
    ckpt.save_checkpoint(tmp_path, arrays, {"slice": 1})
    partial = tmp_path / f".{ckpt.CHECKPOINT_FILE}.abc{'.tmp'}"
    partial.write_bytes(b"PK\x03\x04 truncated zip")
    loaded, meta = ckpt.load_checkpoint(tmp_path)
    assert meta["slice"] == 1 and meta["format"] == ckpt.FORMAT_VERSION
    assert loaded.keys() == arrays.keys()
    for k in arrays:
        np.testing.assert_array_equal(loaded[k], arrays[k])
        assert loaded[k].dtype == arrays[k].dtype
    assert not partial.exists()  # cleaned up, never read


def test_a_corrupted_checkpoint_is_an_error_not_a_restart(tmp_path):
    (tmp_path / ckpt.CHECKPOINT_FILE).write_bytes(b"not a zip file")
    with pytest.raises(ckpt.CheckpointError, match="unreadable"):
        ckpt.load_checkpoint(tmp_path)
    assert ckpt.load_checkpoint(tmp_path / "missing") is None


def test_unflatten_checks_shapes_and_dtypes():
    template = {"a": jax.ShapeDtypeStruct((2, 3), np.float32), "b": jax.ShapeDtypeStruct((2,), np.uint32)}
    arrays = ckpt.flatten_tree("t", {"a": np.ones((2, 3), np.float32), "b": np.zeros(2, np.uint32)})
    restored = ckpt.unflatten_tree("t", arrays, template)
    assert restored["a"].shape == (2, 3) and restored["b"].dtype == np.uint32
    assert sorted(arrays) == ["t/a", "t/b"]  # named by path in the tree, not by position
    with pytest.raises(ckpt.CheckpointError, match="t/a is float32"):
        ckpt.unflatten_tree("t", {**arrays, "t/a": np.ones((2, 4), np.float32)}, template)
    assert ckpt.unflatten_tree("t", {**arrays, "t/a": np.ones((5, 3), np.float32)}, template, leading=False)["a"].shape == (5, 3)


def test_a_leaf_added_to_a_state_leaves_every_other_leaf_where_it_was_and_a_missing_one_is_named():
    before = {"actor": np.ones(2, np.float32), "opt": {"mu": np.zeros(2, np.float32)}}
    after = {"actor": jax.ShapeDtypeStruct((2,), np.float32), "alpha": jax.ShapeDtypeStruct((), np.float32),
             "opt": {"mu": jax.ShapeDtypeStruct((2,), np.float32)}}
    arrays = ckpt.flatten_tree("s", before)
    assert ckpt.flatten_tree("s", {**before, "alpha": np.float32(1)}).keys() - arrays.keys() == {"s/alpha"}
    with pytest.raises(ckpt.CheckpointError, match="it lacks s/alpha"):
        ckpt.unflatten_tree("s", arrays, after)
    with pytest.raises(ckpt.CheckpointError, match="no place for s/stale"):
        ckpt.unflatten_tree("s", {**arrays, "s/stale": np.zeros(1)}, {"actor": after["actor"], "opt": after["opt"]})


def test_params_round_trip_through_orbax(tmp_path):
    params = {"actor": {"params": {"Dense_0": {"kernel": np.arange(12, dtype=np.float32).reshape(2, 3, 2)}}}}
    ckpt.save_params(tmp_path, params)
    ckpt.save_params(tmp_path, params)  # overwriting is fine
    loaded = ckpt.load_params(tmp_path)
    np.testing.assert_array_equal(loaded["actor"]["params"]["Dense_0"]["kernel"], params["actor"]["params"]["Dense_0"]["kernel"])
    with pytest.raises(FileNotFoundError):
        ckpt.load_params(tmp_path / "nothing")


# --------------------------------------------------------------------------- slices
def test_member_slices_pad_the_last_slice():
    slices = slicing.member_slices(8, 3)
    assert [s.tolist() for s, _ in slices] == [[0, 1, 2], [3, 4, 5], [6, 7, 7]]
    assert [n for _, n in slices] == [3, 3, 2]
    assert [s.tolist() for s, _ in slicing.member_slices(4, 0)] == [[0, 1, 2, 3]]
    assert [s.tolist() for s, _ in slicing.member_slices(2, 5)] == [[0, 1]]


# --------------------------------------------------------------------------- resume (trains: one compile)
@pytest.fixture(scope="module")
def population():
    return make_population(CONFIG, SWEEP, seeds=2)


@pytest.fixture(scope="module")
def trainer():
    return make_train(CONFIG)


@pytest.fixture(scope="module")
def uninterrupted(population, trainer):
    return driver.run_population(CONFIG, population, trainer=trainer)


def stop_after(chunks: int):
    """A progress_fn that presses Ctrl-C after ``chunks`` chunks (after their checkpoint)."""
    calls = []

    def progress(step, metrics):
        calls.append((step, dict(metrics)))
        if len(calls) == chunks:
            raise KeyboardInterrupt

    return progress, calls


def assert_resumed_from(result: driver.RunResult, chunks_done: int):
    """``result`` trained only the chunks after ``chunks_done`` of the 9 (it did not start over)."""
    real_members = [3, 3, 2]  # per slice: the last slice's padding member does not count
    remaining = range(chunks_done, 3 * CONFIG.num_chunks)
    expected = sum(real_members[i // CONFIG.num_chunks] * CONFIG.eval_every for i in remaining)
    assert result.timings["agent_steps_trained"] == expected
    # ... and the run's timings add the interrupted call's, up to its checkpoint: every agent-step once
    run = result.timings["run"]
    assert run["calls"] == 2 and run["agent_steps_trained"] == sum(real_members) * CONFIG.total_steps
    assert len(run["first_chunk"]) == 2 and run["chunks"] > result.timings["chunks"] > 0


def assert_same_results(a: driver.RunResult, b: driver.RunResult):
    for table in ("episodes", "evaluations", "losses"):
        ta, tb = getattr(a, table), getattr(b, table)
        assert ta.keys() == tb.keys()
        for column in ta:
            np.testing.assert_array_equal(ta[column], tb[column], err_msg=f"{table}.{column}")
    jax.tree.map(np.testing.assert_array_equal, a.params, b.params)


@pytest.mark.slow
def test_records_cover_every_real_member_and_chunk(uninterrupted, population):
    ev = uninterrupted.evaluations
    assert sorted(set(ev["member"].tolist())) == list(range(population.size))  # padding dropped
    assert len(ev["member"]) == population.size * CONFIG.num_chunks * CONFIG.eval_episodes
    assert sorted(set(ev["step"].tolist())) == [1000, 2000, 3000]
    assert len(uninterrupted.losses["member"]) == population.size * CONFIG.num_chunks
    eps = uninterrupted.episodes
    assert np.all(eps["terminated"] | (eps["length"] == 200))  # the goal, or the 200-step time limit
    for member in range(population.size):  # one env per member: episodes tile its steps
        mine = eps["member"] == member
        np.testing.assert_array_equal(np.cumsum(eps["length"][mine]), eps["step"][mine])
    actor_kernel = uninterrupted.params["actor"]["params"]["MLP_0"]["Dense_0"]["kernel"]
    assert actor_kernel.shape[0] == population.size
    assert not np.array_equal(actor_kernel[0], actor_kernel[1])  # different seeds, different networks


@pytest.mark.slow
def test_slices_give_the_results_of_one_whole_population(population, uninterrupted):
    """8 members in slices of 3 (the last padded) against all 8 in one program: members are independent.

    The two programs batch the members differently, so float rounding differs a little and
    training amplifies it over chunks; the first chunk's records agree to rounding, which a
    member trained with another member's seed or hyperparameters would not.
    """
    whole = driver.run_population(CONFIG.replace(members_per_slice=8), population)
    for table in ("evaluations", "episodes"):
        a, b = getattr(uninterrupted, table), getattr(whole, table)
        order_a, order_b = (np.lexsort((t["step"], t["member"])) for t in (a, b))  # rows come slice by slice in a
        np.testing.assert_array_equal(a["member"][order_a], b["member"][order_b])
        np.testing.assert_array_equal(a["step"][order_a], b["step"][order_b])
        first = a["step"][order_a] <= CONFIG.eval_every
        np.testing.assert_allclose(a["return"][order_a][first], b["return"][order_b][first], rtol=1e-3, atol=1e-4, err_msg=table)
        np.testing.assert_allclose(a["return"][order_a], b["return"][order_b], atol=1.0, err_msg=table)  # drift, not a mix-up


@pytest.mark.slow
@pytest.mark.parametrize("stop_at, every", [(4, 1), (5, 2)])
def test_interrupted_and_resumed_equals_uninterrupted(tmp_path, population, trainer, uninterrupted, stop_at, every):
    progress, calls = stop_after(stop_at)
    with pytest.raises(KeyboardInterrupt):
        driver.run_population(CONFIG, population, progress_fn=progress, checkpoint_dir=tmp_path, checkpoint_every=every, trainer=trainer)
    meta = ckpt.load_checkpoint_meta(tmp_path)
    expected = stop_at - stop_at % every  # the last checkpointed chunk
    assert meta["slice"] * CONFIG.num_chunks + meta["chunks_done"] == expected
    assert [m["agent_steps"] for _, m in calls] == [1000 * n for n in (3, 6, 9, 12, 15)][:stop_at]

    (tmp_path / f".{ckpt.CHECKPOINT_FILE}.xyz.tmp").write_bytes(b"garbage of an interrupted write")
    progress, calls = stop_after(10**9)
    resumed = driver.run_population(CONFIG, population, progress_fn=progress, checkpoint_dir=tmp_path, trainer=trainer)
    assert len(calls) == 3 * CONFIG.num_chunks - expected
    assert calls[0][1]["agent_steps_start"] == 3000 * expected
    assert_resumed_from(resumed, expected)
    assert_same_results(resumed, uninterrupted)


@pytest.mark.slow
def test_checkpoint_seconds_checkpoints_by_wall_time_and_at_every_slice_end(tmp_path, population, trainer, uninterrupted,
                                                                         monkeypatch):
    """With ``checkpoint_seconds`` alone, a checkpoint follows the first chunk that ends that long after the last one
    (here a clock that moves 3 s a chunk, checkpoints every 5 s: after the 2nd chunk of a slice), and every slice's
    last chunk; the run's results are those of an uninterrupted run."""
    now, saved = [0.0], []
    monkeypatch.setattr(driver._ChunkLoop, "clock", staticmethod(lambda: now[0]))
    real_save = driver.save
    monkeypatch.setattr(driver, "save", lambda _dir, position, *a: (saved.append((position.slice, position.chunks_done)),
                                                                    real_save(_dir, position, *a)))

    def progress(step, metrics):
        now[0] += 3.0

    result = driver.run_population(CONFIG, population, progress_fn=progress, checkpoint_dir=tmp_path, checkpoint_every=None,
                                   checkpoint_seconds=5.0, trainer=trainer)
    assert CONFIG.num_chunks == 3
    slices = len(saved) // 2
    assert slices > 1 and saved == [p for s in range(slices) for p in ((s, 2), (s + 1, 0))]  # 6 s on, then the slice's end
    assert_same_results(result, uninterrupted)
    with pytest.raises(ValueError, match="checkpoint_seconds must be > 0 or None"):
        driver.run_population(CONFIG, population, checkpoint_seconds=0.0, trainer=trainer)


@pytest.mark.slow
def test_stop_fn_checkpoints_the_chunk_it_stops_after(tmp_path, population, trainer, uninterrupted):
    asked = []

    def stop_after_five():
        asked.append(1)
        return len(asked) == 5

    with pytest.raises(KeyboardInterrupt):
        driver.run_population(CONFIG, population, checkpoint_dir=tmp_path, checkpoint_every=3, trainer=trainer, stop_fn=stop_after_five)
    meta = ckpt.load_checkpoint_meta(tmp_path)
    assert meta["slice"] * CONFIG.num_chunks + meta["chunks_done"] == 5  # not 3, the cadence's last
    resumed = driver.run_population(CONFIG, population, checkpoint_dir=tmp_path, trainer=trainer, stop_fn=lambda: False)
    assert_resumed_from(resumed, 5)
    assert_same_results(resumed, uninterrupted)


@pytest.mark.slow
def test_an_interrupted_checkpoint_write_keeps_the_last_good_one(tmp_path, population, trainer, uninterrupted, monkeypatch):
    real_savez, saves = np.savez, []

    def savez_interrupted_on_third(file, **arrays):
        saves.append(1)
        if len(saves) == 3:
            file.write(b"PK partial")
            raise KeyboardInterrupt
        real_savez(file, **arrays)

    monkeypatch.setattr(np, "savez", savez_interrupted_on_third)
    with pytest.raises(KeyboardInterrupt):
        driver.run_population(CONFIG, population, checkpoint_dir=tmp_path, trainer=trainer)
    monkeypatch.setattr(np, "savez", real_savez)
    assert ckpt.load_checkpoint_meta(tmp_path)["chunks_done"] == 2  # the second save, intact
    assert [p.name for p in tmp_path.iterdir()] == [ckpt.CHECKPOINT_FILE]
    resumed = driver.run_population(CONFIG, population, checkpoint_dir=tmp_path, trainer=trainer)
    assert_resumed_from(resumed, 2)
    assert_same_results(resumed, uninterrupted)


@pytest.mark.slow
def test_a_finished_checkpoint_gives_the_results_without_training(tmp_path, population, trainer, uninterrupted):
    driver.run_population(CONFIG, population, checkpoint_dir=tmp_path, trainer=trainer)
    progress, calls = stop_after(10**9)
    again = driver.run_population(CONFIG, population, progress_fn=progress, checkpoint_dir=tmp_path, trainer=trainer)
    assert calls == [] and again.timings["agent_steps_trained"] == 0
    assert_same_results(again, uninterrupted)


def test_a_checkpoint_of_another_run_is_refused(tmp_path, population, trainer):
    ckpt.save_checkpoint(tmp_path, {}, {**resume.run_fingerprint(CONFIG, population, 3), "seeds": [9] * population.size})
    with pytest.raises(ckpt.CheckpointError, match="another run.*seeds"):
        driver.run_population(CONFIG, population, checkpoint_dir=tmp_path, trainer=trainer)


# --------------------------------------------------------------------------- checkpoints of older versions
NEW_FIELDS = ("algorithm", "policy_delay", "policy_noise", "noise_clip")  # Config fields added with the algorithm seam


@pytest.mark.slow
def test_a_checkpoint_that_predates_a_metric_and_config_fields_resumes(tmp_path, population, trainer, uninterrupted):
    """A checkpoint without the q_mean records and without the config fields added since: it resumes, with
    the same results, q_mean NaN for the chunks it holds, and a warning that says so."""
    progress, _ = stop_after(4)
    with pytest.raises(KeyboardInterrupt):
        driver.run_population(CONFIG, population, progress_fn=progress, checkpoint_dir=tmp_path, trainer=trainer)
    arrays, meta = ckpt.load_checkpoint(tmp_path)
    del arrays["records/losses/q_mean"]
    meta["config"] = {k: v for k, v in meta["config"].items() if k not in NEW_FIELDS}
    meta["hparams"] = {k: v for k, v in meta["hparams"].items() if k not in NEW_FIELDS}
    ckpt.save_checkpoint(tmp_path, arrays, {k: v for k, v in meta.items() if k != "format"})
    held = arrays["records/losses/member"].size

    with pytest.warns(resume.ResumeWarning, match="predates the metric.*losses.q_mean"):
        resumed = driver.run_population(CONFIG, population, checkpoint_dir=tmp_path, trainer=trainer)
    assert_resumed_from(resumed, 4)
    q_mean = resumed.losses["q_mean"]
    assert np.isnan(q_mean[:held]).all() and held == 4 * 3  # four chunks of three members
    np.testing.assert_array_equal(q_mean[held:], uninterrupted.losses["q_mean"][held:])
    resumed.losses["q_mean"] = uninterrupted.losses["q_mean"]
    assert_same_results(resumed, uninterrupted)


def test_a_checkpoint_without_a_record_column_it_cannot_do_without_is_refused():
    schema = records.tables(make_train(CONFIG).algorithm.metrics)
    arrays = records.Records(schema).to_arrays()
    del arrays["records/episodes/return"]
    with pytest.raises(ckpt.CheckpointError, match="has no episodes.return records"):
        records.Records.from_arrays(arrays, schema)
