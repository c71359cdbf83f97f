"""Greedy runs of continuing tasks report subtask executions that go round in circles
(``CircleWatch``), instead of running them silently to the horizon."""

from deepmaxq import load_config, maxq_team
from deepmaxq.domain import CircleWatch, get_domain
from deepmaxq.envs.agv import AGVConfig, agv_hierarchy


class Scripted:
    """A driver over a fixed list of (agent, observation, the task stack its decision there
    leaves): as on an AEC driver, the stack before a step is the previous decision's."""

    def __init__(self, situations):
        self.situations = list(situations)
        self.agent = self
        self.agents = [self, self]
        self.index = {"a": 0, "b": 1}
        self.stack = ()

    def turn(self):
        name, obs, _ = self.situations[0]
        return name, obs

    def decision_state(self):
        return self.stack

    def step(self, auto_reset=True):
        self.stack = self.situations.pop(0)[2]
        return 1.0, not self.situations


NAV = ((0, 3), (3, 7))  # Root -> Nav, Nav -> a move
NAV_OTHER_MOVE = ((0, 3), (3, 8))  # the same execution of Nav, the other move
OTHER_NAV = ((0, 4), (4, 7))


def watched(situations) -> CircleWatch:
    driver, watch = Scripted(situations), CircleWatch()
    while not watch.step(driver)[1]:
        pass
    return watch


def test_a_subtask_that_comes_back_to_an_observation_is_counted_once_and_reported_stuck():
    w = watched([("a", 1, NAV), ("a", 2, NAV_OTHER_MOVE), ("a", 1, NAV), ("a", 2, NAV), ("a", 1, NAV), ("b", 0, ((0, 5),))])
    assert (w.circling, w.stuck_agents) == (1, 1)


def test_revisits_at_the_root_in_another_execution_or_by_another_agent_are_not_circles():
    root_only = ((0, 5),)  # the root runs a primitive (Wait): a continuing task revisits freely
    w = watched([("a", 1, root_only), ("a", 1, root_only), ("a", 1, NAV), ("b", 1, NAV), ("a", 1, OTHER_NAV),
                 ("a", 2, NAV), ("a", 1, NAV), ("b", 9, root_only)])
    assert (w.circling, w.stuck_agents) == (0, 0)


def test_the_first_observation_of_a_new_execution_is_its_own():
    """Read before the step, the stack would still be the ended Nav's, and obs 2 a circle of it."""
    w = watched([("a", 1, NAV), ("a", 2, NAV), ("a", 3, NAV), ("a", 2, OTHER_NAV), ("a", 4, OTHER_NAV), ("b", 0, ((0, 5),))])
    assert (w.circling, w.stuck_agents) == (0, 0)


def test_the_situation_in_which_the_horizon_cuts_the_run_is_no_decision():
    w = watched([("a", 1, NAV), ("a", 2, NAV), ("a", 1, NAV)])  # the last one ends the run
    assert (w.circling, w.stuck_agents) == (0, 0)


def test_an_untrained_agv_team_runs_round_the_loop_and_the_evaluation_says_so():
    """All values 0: every tie goes to the first child, Forward, so a Nav whose target is off
    the main loop never branches off to it."""
    cfg = load_config(data={"env": {"id": "agv", "kwargs": {"regime": "fast"}}, "learner": {"name": "coop"},
                            "budget": {"sim_time": 1}, "eval": {"horizon": 300}})
    dom = get_domain("agv")
    kw = dom.parse_kwargs(cfg.env.kwargs)
    team = maxq_team(agv_hierarchy(AGVConfig.fast()), 4)
    team.training = False
    ev = dom.greedy_evaluation(team, kw, cfg)
    assert ev["circling"] >= 1 and 1 <= ev["stuck_agvs"] <= 4, ev
