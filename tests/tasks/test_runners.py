"""The episode loop on a fake env runner: shares, idle slots, the oracle stop, video failure."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from rimbench.errors import RimbenchError
from rimbench.tasks.actions import Action
from rimbench.tasks.metrics import metric_keys
from rimbench.tasks.results import read_episode_results
from rimbench.tasks.runners import (EpisodeLoop, EpisodeState, EpisodeVideos, FinishedEpisodes,
                                    episode_seed, share)

LENGTH = {"0": 2, "1": 4, "2": 1}   # steps each fake episode lasts


class FakeRunner:
    """Envs whose episode ends after LENGTH[id] steps; in reach of the goal from step 1."""

    def __init__(self, episodes, num_envs):
        self.episodes, self.num_envs = episodes, num_envs
        self.running = [None] * num_envs
        self.sent: list[list[int]] = []

    def _info(self, slot):
        eid, t = self.running[slot]
        return {**{k: float(t) for k in metric_keys()}, "position": [float(t), 0.0],
                "heading": 0.0, "oracle_success": float(t >= 1)}

    def reset(self, slot, index, seed):
        assert seed == episode_seed(5, self.episodes[index].episode_id)
        self.running[slot] = (self.episodes[index].episode_id, 0)
        return {"objectgoal": np.array([index])}, self._info(slot)

    def step(self, actions):
        self.sent.append(list(actions))
        out = []
        for slot, (eid, t) in enumerate(self.running):
            self.running[slot] = (eid, t + 1)
            ended = t + 1 >= LENGTH[eid] or actions[slot] == int(Action.STOP)
            out.append(({"objectgoal": np.array([0])}, ended, self._info(slot)))
        return out


class Forward:
    name = "forward"

    def reset(self, index, objectgoal, seed=None):
        pass

    def act(self, batch):
        return np.full(len(batch["objectgoal"]), int(Action.MOVE_FORWARD))


def episodes():
    return [SimpleNamespace(episode_id=str(i), scene_id="h", object_category="bed",
                            info={"geodesic_distance": 1.0}) for i in range(3)]


def run(tmp_path, num_envs, oracle_stop=False, agent=None):
    tmp_path.mkdir(parents=True, exist_ok=True)
    eps = episodes()
    finished: dict = {}
    sink = FinishedEpisodes(tmp_path / "episodes.jsonl", finished, eps, "test", progress=False)
    runner = FakeRunner(eps, num_envs)
    videos = EpisodeVideos(tmp_path / "videos", set(), scenes=None, episode_set=None)
    loop = EpisodeLoop(agent or Forward(), runner, share(list(enumerate(eps)), num_envs), 5,
                       sink, videos, oracle_stop)
    loop.run()
    sink.close()
    return finished, runner


def test_every_episode_is_recorded_once_with_one_or_two_envs(tmp_path):
    one, _ = run(tmp_path / "one", 1)
    two, runner = run(tmp_path / "two", 2)
    assert sorted(one) == sorted(two) == ["0", "1", "2"]
    for eid, record in two.items():
        assert record["actions"] == one[eid]["actions"] == [int(Action.MOVE_FORWARD)] * LENGTH[eid]
        assert record["seed"] == episode_seed(5, eid) and record["steps"] == LENGTH[eid]
    assert [r["episode_id"] for r in read_episode_results(tmp_path / "two" / "episodes.jsonl")] \
        == ["2", "0", "1"]   # in the order they end: slot 0 runs 0 then 1, slot 1 runs 2
    # slot 1's share (episode 2) ends after one step: it is sent stop until slot 0 finishes
    assert [a[1] for a in runner.sent[1:]] == [int(Action.STOP)] * (len(runner.sent) - 1)


def test_oracle_stop_stops_the_first_step_in_reach(tmp_path):
    finished, _ = run(tmp_path, 1, oracle_stop=True)
    for eid, record in finished.items():
        expected = [int(Action.MOVE_FORWARD)] if LENGTH[eid] == 1 else \
            [int(Action.MOVE_FORWARD), int(Action.STOP)]
        assert record["actions"] == expected


def test_bad_policy_output_is_refused(tmp_path):
    class TooMany(Forward):
        def act(self, batch):
            return np.zeros(3, dtype=int)

    class OutOfRange(Forward):
        def act(self, batch):
            return np.full(len(batch["objectgoal"]), 99)

    with pytest.raises(RimbenchError, match="returned 3 actions for a batch of 1"):
        run(tmp_path / "a", 1, agent=TooMany())
    with pytest.raises(RimbenchError, match="returned action 99"):
        run(tmp_path / "b", 1, agent=OutOfRange())


def test_a_video_that_cannot_be_written_stops_all_videos(capsys):
    class Broken:
        aborted = False

        def add(self, *args, **kwargs):
            raise OSError("no codec")

        def abort(self):
            self.aborted = True

    videos = EpisodeVideos(None, {"0", "1"}, scenes=None, episode_set=None)
    broken = Broken()
    state = EpisodeState(0, episodes()[0], 1, {"position": [0.0, 0.0]}, video=broken)
    videos.frame(state, {"rgb": np.zeros((2, 2, 3), np.uint8)}, {"heading": 0.0}, False)
    assert broken.aborted and state.video is None and not videos.enabled
    assert "cannot write MP4 videos (no codec)" in capsys.readouterr().err
    assert videos.recorder(episodes()[1]) is None   # no scene is even loaded for the next one
