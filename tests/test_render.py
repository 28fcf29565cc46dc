"""Watching saved policies: frames, animations, the agents' own environments,
and restoring the final policies of a finished run only when it retrains equal."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from surprise_lib.chapters import animation, render
from surprise_lib.engine.teaching import TeachingConfig
from surprise_lib.experiments import restore
from surprise_lib.experiments.runner import execute
from surprise_lib.experiments.sweeps import RunSpec

torch.set_num_threads(1)


def push_right(policy) -> None:
    """Make a categorical cart-pole policy push right whatever it sees."""
    with torch.no_grad():
        for p in policy.parameters():
            p.zero_()
        policy.logits_net[-1].bias.copy_(torch.tensor([-10.0, 10.0]))


@pytest.fixture
def cartpole_run(tmp_path: Path) -> Path:
    """A run folder of the short-track pair whose two policies always push right."""
    from surprise_lib.learning.policies import make_policy

    cfg = TeachingConfig(experiment="cartpole-xlimit", method="ours", seed=0)
    (tmp_path / "config.json").write_text(cfg.to_json(), encoding="utf8")
    (tmp_path / "policies").mkdir()
    import gymnasium as gym

    env = gym.make(cfg.env_id)
    for agent, hidden in [
        ("teacher", cfg.teacher.policy_hidden),
        ("student", cfg.student.policy_hidden),
    ]:
        policy = make_policy(env.observation_space, env.action_space, hidden)
        push_right(policy)
        torch.save(policy.state_dict(), tmp_path / "policies" / f"{agent}_final.pt")
    return tmp_path


def test_rollout_frames_have_the_asked_count_and_size(cartpole_run):
    policy, cfg = render.load_policy(cartpole_run, "teacher")
    episode = render.rollout(
        policy, cfg.env_id, {"x_limit": 100.0}, max_steps=10, frame_every=2, width=160
    )
    assert episode.steps == 10 and not episode.terminated
    assert len(episode.frames) == 1 + 5  # the reset's frame, then every second step
    assert {f.shape for f in episode.frames} == {(107, 160, 3)}  # 600 x 400 scaled
    assert episode.frames[0].dtype == np.uint8


def test_the_students_tighter_track_ends_its_episode_first(cartpole_run):
    anim = render.side_by_side(cartpole_run, frame_every=5, width=120)
    teacher, student = anim.episodes
    assert teacher.env_kwargs["x_limit"] == 3.6 and student.env_kwargs["x_limit"] == 2.4
    assert student.terminated and teacher.terminated
    # The Student leaves its 2.4 m track while the Teacher still has track left.
    assert student.steps < teacher.steps
    assert "2.4" in anim.alt and "3.6" in anim.alt and "Student" in anim.alt


def test_side_by_side_samples_the_actions_when_asked(tmp_path: Path):
    """deterministic=False reaches the rollouts: an untrained policy's sampled
    actions differ from its most likely ones, and the same seed draws them again."""
    import gymnasium as gym

    from surprise_lib.learning.policies import make_policy

    cfg = TeachingConfig(experiment="cartpole-xlimit", method="ours", seed=0)
    (tmp_path / "config.json").write_text(cfg.to_json(), encoding="utf8")
    (tmp_path / "policies").mkdir()
    env = gym.make(cfg.env_id)
    torch.manual_seed(0)
    for agent, hidden in [("teacher", cfg.teacher.policy_hidden),
                          ("student", cfg.student.policy_hidden)]:  # fmt: skip
        policy = make_policy(env.observation_space, env.action_space, hidden)
        torch.save(policy.state_dict(), tmp_path / "policies" / f"{agent}_final.pt")
    kwargs = dict(max_steps=40, frame_every=20, width=60)
    steady = render.side_by_side(tmp_path, **kwargs)
    drawn = render.side_by_side(tmp_path, deterministic=False, **kwargs)
    again = render.side_by_side(tmp_path, deterministic=False, **kwargs)
    assert [e.actions for e in drawn.episodes] == [e.actions for e in again.episodes]
    assert [e.actions for e in drawn.episodes] != [e.actions for e in steady.episodes]


def test_animation_decodes_to_its_frames(cartpole_run):
    anim = render.side_by_side(cartpole_run, max_steps=12, frame_every=3, width=100)
    image = Image.open(io.BytesIO(anim.data))
    assert image.format == "WEBP" and image.is_animated
    assert image.n_frames == anim.n_frames == 1 + 4
    assert image.size == (anim.width, anim.height) and anim.width == 2 * 100
    html = anim._repr_html_()
    assert html.startswith('<img class="agent-animation" src="data:image/webp;base64,')
    assert "alt=" in html and "http" not in html


def test_gif_and_bad_arguments():
    frames = [np.full((8, 10, 3), v, np.uint8) for v in (0, 128, 255)]
    gif = animation.animate(frames, format="gif", fps=10)
    assert Image.open(io.BytesIO(gif.data)).n_frames == 3 and gif.mime == "image/gif"
    with pytest.raises(ValueError, match="format must be one of webp, gif, got 'mp4'"):
        animation.animate(frames, format="mp4")
    with pytest.raises(ValueError, match="frames is empty"):
        animation.animate([])
    with pytest.raises(ValueError, match="one size"):
        animation.animate([frames[0], np.zeros((4, 4, 3), np.uint8)])


def test_deterministic_actions_are_the_mean_and_the_most_likely(cartpole_run):
    from surprise_lib.learning.policies import GaussianPolicy

    policy, _ = render.load_policy(cartpole_run, "student")
    assert render._deterministic(policy)(np.zeros(5, np.float32)) == 1
    gaussian = GaussianPolicy(2, 1, (4,))
    obs = np.array([0.1, -0.2], np.float32)
    expected = gaussian.mean_net(torch.as_tensor(obs)[None])[0].detach().numpy()
    np.testing.assert_array_equal(render._deterministic(gaussian)(obs), expected)


def test_a_folder_without_policies_names_itself_and_the_files(tmp_path):
    cfg = TeachingConfig(experiment="mountaincar-power", method="ours", seed=0)
    (tmp_path / "config.json").write_text(cfg.to_json(), encoding="utf8")
    with pytest.raises(FileNotFoundError) as err:
        render.load_policy(tmp_path, "student")
    message = str(err.value)
    assert str(tmp_path) in message and "student_final.pt" in message
    assert "saved there: nothing" in message
    with pytest.raises(FileNotFoundError, match="teacher_epoch7.pt"):
        render.load_policy(tmp_path, "teacher", epoch=7)
    with pytest.raises(ValueError, match="agent must be one of teacher, student, got 'pupil'"):
        render.load_policy(tmp_path, "pupil")


def test_restore_writes_the_policies_the_run_ended_with(tmp_path):
    cfg = TeachingConfig(
        experiment="cartpole-xlimit", method="ours", seed=3, epochs=2, batch_size=200
    )
    assert execute(RunSpec(cfg, "tiny"), tmp_path).status == "done"
    run_dir = next(tmp_path.rglob("manifest.json")).parent
    kept = {p.name: p.read_bytes() for p in (run_dir / "policies").glob("*_final.pt")}
    assert sorted(kept) == ["student_final.pt", "teacher_final.pt"]
    for name in kept:
        (run_dir / "policies" / name).unlink()
    report = restore.restore_final_policies(run_dir)
    assert report["files"] == ["teacher_final.pt", "student_final.pt"]
    for name, data in kept.items():
        restored = torch.load(run_dir / "policies" / name, weights_only=True)
        original = torch.load(io.BytesIO(data), weights_only=True)
        assert restored.keys() == original.keys()
        assert all(torch.equal(restored[k], original[k]) for k in original)
    assert json.loads((run_dir / "policies" / "restored.json").read_text())["epochs_checked"] == 2


def test_restore_refuses_a_history_that_differs(tmp_path):
    from surprise_lib.experiments import results

    cfg = TeachingConfig(
        experiment="mountaincar-power", method="surprise", seed=1, epochs=2, batch_size=200
    )
    assert execute(RunSpec(cfg, "tiny"), tmp_path).status == "done"
    run_dir = next(tmp_path.rglob("manifest.json")).parent
    for p in (run_dir / "policies").glob("*"):
        p.unlink()
    # Another run's history, vouched for by the manifest: as if made on another CPU.
    manifest = results.read_manifest(run_dir)
    table = results.read_history(run_dir, manifest)
    table.loc[1, "teacher_surprise"] += 0.25
    text = results.history_csv(table)
    (run_dir / "history.csv").write_text(text, encoding="utf8")
    manifest["history_sha256"] = results.sha256(text)
    (run_dir / "manifest.json").write_text(json.dumps(manifest), encoding="utf8")
    with pytest.raises(
        restore.HistoryMismatch,
        match=r"epoch 1; largest difference 0\.25 in "
        r"column 'teacher_surprise'.*nothing written",
    ):
        restore.restore_final_policies(run_dir)
    assert not list((run_dir / "policies").glob("*"))


def test_saved_runs_lists_folders_with_both_final_policies(tmp_path):
    for path in [
        "ours/default/seed1",
        "ours/default/seed0",
        "ours/authors-fit/seed0",
        "surprise/default/seed0",
        "ours/default/seed2",
    ]:
        (tmp_path / "x" / path / "policies").mkdir(parents=True)
        for agent in ("teacher", "student"):
            if path != "ours/default/seed2" or agent == "teacher":
                (tmp_path / "x" / path / "policies" / f"{agent}_final.pt").touch()
    found = [
        p.relative_to(tmp_path / "x").as_posix() for p in render.saved_runs(tmp_path, "x", "ours")
    ]
    assert found == ["ours/default/seed0", "ours/default/seed1", "ours/authors-fit/seed0"]
    teachers = render.saved_runs(tmp_path, "x", "ours", "default", agents=("teacher",))
    assert [p.name for p in teachers] == ["seed0", "seed1", "seed2"]
    assert render.saved_runs(tmp_path, "missing") == []


def test_sampled_rollout_draws_what_analysis_replay_draws(cartpole_run):
    """deterministic=False: the same actions as a replay of the same snapshot and seed."""
    from surprise_lib.analysis import verdicts as analysis
    from surprise_lib.experiments import results
    from surprise_lib.learning.policies import make_policy

    cfg = results.read_config(cartpole_run)
    import gymnasium as gym

    env = gym.make(cfg.env_id)
    torch.manual_seed(0)
    policy = make_policy(env.observation_space, env.action_space, cfg.teacher.policy_hidden)
    torch.save(policy.state_dict(), cartpole_run / "policies" / "teacher_epoch3.pt")
    (replayed,) = analysis.replay(cartpole_run, 3, seed=5)
    loaded, _ = render.load_policy(cartpole_run, "teacher", epoch=3)
    episode = render.rollout(
        loaded,
        cfg.env_id,
        cfg.teacher_env_kwargs,
        seed=5,
        frame_every=50,
        width=32,
        deterministic=False,
    )
    assert episode.actions == replayed.action.tolist()
    assert episode.total_reward == replayed.reward.sum()
    greedy = render.rollout(
        loaded, cfg.env_id, cfg.teacher_env_kwargs, seed=5, frame_every=50, width=32
    )
    assert greedy.actions != episode.actions  # the most likely action, not a draw


def test_an_animation_is_stored_once_in_a_notebook():
    """The text a notebook keeps beside the HTML is one short line, not the bytes."""
    anim = animation.animate([np.zeros((8, 8, 3), np.uint8)] * 2)
    assert repr(anim) == f"<webp animation, 8 x 8 px, 2 frames, {len(anim.data) / 1000:.0f} kB>"


def test_a_running_cheetah_stays_in_the_picture():
    """The tracking camera follows the torso: moved 10 and 50 m along the
    track, the cheetah's tan body is still drawn, as at the start."""
    import gymnasium as gym
    import mujoco

    env = gym.make(
        "surprise_lib/SparseHalfCheetah-v0", render_mode="rgb_array", width=160, height=120
    )
    env.reset(seed=0)
    drawn = []
    for x in (0.0, 10.0, 50.0):
        data = env.unwrapped.data
        data.qpos[0] = x
        mujoco.mj_forward(env.unwrapped.model, data)
        f = env.render().astype(int)
        tan = (f[..., 0] > 150) & (f[..., 1] > 90) & (f[..., 1] < 200) & (f[..., 2] < 130)
        drawn.append(int(tan.sum()))
    env.close()
    assert min(drawn) > 100, drawn


def test_panel_titles_fit_and_say_what_a_switched_off_knob_means():
    assert animation._knobs({"head_angle_limit": None}) == "no head angle limit"
    assert animation._knobs({"x_limit": 2.4, "head_angle_limit": 1.0}) == (
        "head angle limit 1.0, x limit 2.4"
    )
    assert animation._knobs({"forward_only": True, "frame_skip": 1}) == "forward only, frame skip 1"
    assert animation._knobs({"forward_only": False}) == "no forward only"
    frame = np.zeros((40, 300, 3), np.uint8)  # a HalfCheetah panel is 300 px wide
    long = "surprise-maximising Teacher (no head angle limit)"
    panel = animation._panel(frame, long, "step 0", ended=False)
    strip = panel[: panel.shape[0] - 40]
    ink = np.where((strip < 128).any(axis=(0, 2)))[0]
    assert ink.max() < 300 - 2, "the title runs off the panel"


def test_a_panel_names_the_knobs_as_the_environment_holds_them():
    """A config read back from JSON holds frame_skip 1.0; the title says 1."""
    episode = render.rollout(
        lambda obs: np.zeros(6, np.float32),
        "surprise_lib/SparseHalfCheetah-v0",
        {"forward_only": True, "frame_skip": 1.0},
        max_steps=2,
        frame_every=1,
        width=32,
    )
    assert episode.env_kwargs == {"forward_only": True, "frame_skip": 1}
    assert type(episode.env_kwargs["frame_skip"]) is int
    assert animation._knobs(episode.env_kwargs) == "forward only, frame skip 1"


def test_restore_sends_a_run_of_the_single_run_loop_to_that_loop_s_code(tmp_path):
    """A run of the retired single-run loop (its manifest names no engine) is not
    retrained here: the error names the commit that has that loop and the commands."""
    from surprise_lib.experiments import results

    cfg = TeachingConfig(
        experiment="cartpole-xlimit", method="trpo", seed=0, epochs=1, batch_size=200
    )
    assert execute(RunSpec(cfg, "tiny"), tmp_path).status == "done"
    run_dir = next(tmp_path.rglob("manifest.json")).parent
    manifest = results.read_manifest(run_dir)
    del manifest["engine"]
    (run_dir / "manifest.json").write_text(json.dumps(manifest), encoding="utf8")
    with pytest.raises(ValueError) as err:
        restore.restore_final_policies(run_dir)
    message = str(err.value)
    assert "single-run loop" in message and restore.LAST_SINGLE_LOOP in message
    assert f"worktree add --detach /tmp/restore-{restore.LAST_SINGLE_LOOP}" in message
    assert str(run_dir.resolve()) in message
