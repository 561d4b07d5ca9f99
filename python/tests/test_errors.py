"""python › tests: bad arguments raise ValueError (or TypeError for a wrong type) naming the
value — never a crash or a Rust panic."""

from __future__ import annotations

import numpy as np
import pytest

from pickplace_rl import PickPlaceEnv, PickPlaceGoalEnv, PickPlaceVectorEnv, plan

BAD_ARGS = [
    (dict(objects=0), "number of objects must be between 1 and 8, got 0"),
    (dict(objects=9, locations=20), "got 9"),
    (dict(objects=2, locations=2), "number of locations must be between 3 .* got 2"),
    (dict(locations=251), "got 251"),
    (dict(reward="dense"), 'unknown reward "dense"'),
    (dict(observation="pixels"), 'unknown observation "pixels"'),
    (dict(max_steps=0), "max_steps must be a positive integer.*got 0"),
    (dict(render_mode="human"), "unknown render_mode 'human'"),
    (dict(objects=2**70), "objects = 1180591620717411303424 is out of range"),
]


@pytest.mark.parametrize("cls", [PickPlaceEnv, PickPlaceGoalEnv])
@pytest.mark.parametrize("kwargs,message", BAD_ARGS)
def test_bad_constructor_arguments(cls, kwargs, message):
    with pytest.raises(ValueError, match=message):
        cls(**kwargs)


@pytest.mark.parametrize("kwargs,message", [a for a in BAD_ARGS if "render_mode" not in a[0]])
def test_bad_vector_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PickPlaceVectorEnv(2, **kwargs)
    with pytest.raises(ValueError, match="num_envs must be between 1 and 16777216, got 0"):
        PickPlaceVectorEnv(0)


def test_wrong_types_are_type_errors():
    with pytest.raises(TypeError, match="objects must be an integer, got 2.5"):
        PickPlaceEnv(objects=2.5)
    with pytest.raises(TypeError, match="bool"):
        PickPlaceEnv(locations=True)
    env = PickPlaceEnv()
    env.reset(seed=0)
    with pytest.raises(TypeError):
        env.step(1.5)


@pytest.mark.parametrize("action", [-1, 8, 10**6])
def test_action_out_of_range(action):
    for env in (PickPlaceEnv(), PickPlaceGoalEnv()):
        env.reset(seed=0)
        before = env.state
        with pytest.raises(ValueError, match=f"action {action} is out of range: expected 0..=7"):
            env.step(action)
        assert env.state == before
    env = PickPlaceEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=f"action {2**64} is out of range"):
        env.step(2**64)


def test_numpy_actions_are_accepted():
    env = PickPlaceEnv()
    env.reset(seed=0)
    for a in (np.int64(3), np.int32(4), np.uint8(5), np.array(6)):
        env.step(a)


def test_step_before_reset_and_bad_seeds():
    with pytest.raises(RuntimeError, match="reset"):
        PickPlaceEnv().step(0)
    with pytest.raises(ValueError, match="seed must be between 0 and 2\\*\\*64 - 1, got -1"):
        PickPlaceEnv().reset(seed=-1)
    with pytest.raises(TypeError, match="seed must be an integer"):
        PickPlaceEnv().reset(seed="1")


def test_set_state_names_the_bad_field():
    env = PickPlaceEnv()
    with pytest.raises(ValueError, match="arm_pos = 7 is out of range"):
        env.set_state([7, 0, 2, 3, 4, 5])
    with pytest.raises(ValueError, match="length 3, expected 6"):
        env.set_state([1, 0, 2])
    with pytest.raises(ValueError, match="arm_state = 2 disagrees"):
        env.set_state([1, 2, 1, 2, 4, 5])


def test_vector_env_bad_actions():
    vec = PickPlaceVectorEnv(3)
    with pytest.raises(RuntimeError, match="reset"):
        vec.step(np.zeros(3, dtype=np.int64))
    vec.reset(seed=0)
    before = vec.states
    with pytest.raises(ValueError, match="sub-environment 1: action 9 is out of range"):
        vec.step(np.array([0, 9, 0]))
    with pytest.raises(ValueError, match="sub-environment 2: action -1 is out of range"):
        vec.step(np.array([0, 1, -1]))
    with pytest.raises(ValueError, match=r"shape \(2,\), expected \(3,\)"):
        vec.step(np.array([0, 1]))
    with pytest.raises(ValueError, match="must be integers"):
        vec.step(np.array([0.0, 1.0, 2.0]))
    with pytest.raises(ValueError, match="got 2 seeds"):
        vec.reset(seed=[1, 2])
    with pytest.raises(ValueError, match="reset_mask"):
        vec.reset(options={"reset_mask": np.array([1, 0, 1])})
    np.testing.assert_array_equal(vec.states, before)  # nothing was stepped


def test_plan_bad_arguments():
    with pytest.raises(ValueError, match='unknown objective "fast"'):
        plan([1, 0, 2, 3, 4, 5], objective="fast")
    with pytest.raises(ValueError, match="objects 1 and 2 both lie at location 2"):
        plan([1, 0, 2, 2, 4, 5])
    with pytest.raises(ValueError, match="number of locations"):
        plan([1, 0, 2, 3, 4, 5], locations=2)


def test_an_unreachable_goal_is_a_value_error():
    # Two objects with one target: the env steps the state, no plan solves it (it panicked).
    with pytest.raises(ValueError, match="unreachable goal: objects 1 and 2 both have target 4"):
        plan(objects=2, locations=6, state=[1, 0, 2, 3, 4, 4])


def test_a_rust_panic_arrives_as_runtime_error():
    from pickplace_rl import _native

    with pytest.raises(RuntimeError, match="internal error .* boom") as caught:
        _native.force_panic("boom")
    assert isinstance(caught.value, Exception)
    # Every method, constructor and getter of the extension's classes goes through the guard.
    for cls in (_native.EnvCore, _native.VecCore, _native.AgentCore):
        base = cls.__mro__[1]
        for name in vars(base):
            if name == "__new__" or not name.startswith("__"):
                assert name in vars(cls), f"{cls.__name__}.{name} is not guarded"


def test_a_self_referencing_or_deep_config_is_a_value_error():
    from pickplace_rl import resolve_config

    loop: dict = {}
    loop["agent"] = loop
    with pytest.raises(ValueError, match="nested more than 16 tables or lists deep"):
        resolve_config(config=loop)
    deep: dict = {}
    node = deep
    for _ in range(10_000):
        node["x"] = {}
        node = node["x"]
    with pytest.raises(ValueError, match="nested more than 16"):
        resolve_config(config=deep)
    lists: list = []
    lists.append(lists)
    with pytest.raises(ValueError, match="nested more than 16"):
        resolve_config(config={"agent": {"hidden": lists}})


def test_a_vector_env_used_by_two_threads_says_so():
    import threading

    env = PickPlaceVectorEnv(64, objects=2, locations=6)
    env.reset(seed=0)
    # Deterministically: a call made while another thread holds the env.
    env._busy.acquire()
    try:
        with pytest.raises(RuntimeError, match="used by one thread at a time"):
            env.step(np.zeros(64, dtype=np.int64))
    finally:
        env._busy.release()
    # Racing threads: every call either works or raises that error, nothing else.
    errors: list = []

    def hammer() -> None:
        for _ in range(300):
            try:
                env.step(np.full(64, 3, dtype=np.int64))
            except RuntimeError as err:
                if "one thread at a time" not in str(err):
                    errors.append(err)
            except Exception as err:  # noqa: BLE001 - any other error is the failure
                errors.append(err)

    threads = [threading.Thread(target=hammer) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
