"""Parameter classes are JAX pytrees: float fields traced, structure static, one compile per structure.

`hexapod_mjx.params.Validated` registers every parameter class without importing JAX in the
modules that define them (the NumPy runtime imports those); these tests check that each class is
a pytree once the JAX side is imported, that ``jax.jit(f)(ctrl)`` traces a controller's numbers
(a changed gain changes the output, not the program), and that the closed-loop rollout compiles
one program for the thesis controller and a tuned one.
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hexapod_mjx.envs.randomize  # noqa: F401  (the modules below define parameter classes)
import hexapod_mjx.envs.task  # noqa: F401
import hexapod_mjx.runtime.bringup  # noqa: F401
import hexapod_mjx.runtime.safety  # noqa: F401
import hexapod_mjx.training.residual_config  # noqa: F401
import hexapod_mjx.training.tune  # noqa: F401
from hexapod_mjx.controllers import config, gait, stand, walking  # noqa: F401  (stand: HoldGains)
from hexapod_mjx.eval import walk
from hexapod_mjx.params import HexapodParams, Validated
from hexapod_mjx.sim import HexapodSim


def _classes(base: type = Validated) -> list[type]:
    out = []
    for cls in base.__subclasses__():
        out += [cls, *_classes(cls)]
    return out


def _float_count(obj) -> int:
    """Floats a pytree of `obj` must trace, counted from the values (not the declared types):
    every float and tuple-of-floats element, nested groups included, of a robot only its pose."""
    if isinstance(obj, HexapodParams):
        return _float_count(obj.pose)
    count = 0
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if isinstance(value, Validated):
            count += _float_count(value)
        elif isinstance(value, tuple):
            count += sum(isinstance(v, float) for v in value)
        else:
            count += isinstance(value, float) and not isinstance(value, bool)
    return count


@pytest.mark.parametrize("cls", _classes(), ids=lambda c: c.__name__)
def test_every_parameter_class_is_a_pytree_of_its_floats(cls):
    obj = cls()
    leaves, treedef = jax.tree_util.tree_flatten(obj)
    assert not jax.tree_util.all_leaves([obj]), f"{cls.__name__} is not a registered pytree"
    assert len(leaves) == _float_count(obj) and all(type(v) is float for v in leaves)
    assert jax.tree_util.tree_unflatten(treedef, leaves) == obj
    # placeholders, as vmap's axis specs use, rebuild the structure without range checks
    assert jax.tree_util.tree_structure(jax.tree_util.tree_map(lambda _: None, obj)) != treedef
    if leaves:
        paths = [jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_flatten_with_path(obj)[0]]
        assert all(p.startswith(".") for p in paths)  # named by field: `.gait.cycle_time`


def test_structure_is_static_and_numbers_are_leaves():
    ctrl = walking.WalkingController()
    same = jax.tree_util.tree_structure(ctrl)
    tuned = config.default_controller().controller
    assert tuned != ctrl and jax.tree_util.tree_structure(tuned) == same
    pose = ctrl.robot.replace(pose=dict(standing_height=0.28))  # the pose is traced
    assert jax.tree_util.tree_structure(dataclasses.replace(ctrl, robot=pose)) == same
    for other in (
        dataclasses.replace(ctrl, gait=dataclasses.replace(ctrl.gait, pattern="wave", cycle_time=1.5)),
        dataclasses.replace(ctrl, walking=walking.WalkingParams(force_distribution="friction")),
        dataclasses.replace(ctrl, robot=ctrl.robot.replace(body=dict(mass=4.5))),  # the model: static
    ):
        assert jax.tree_util.tree_structure(other) != same


_KIN = np.tile(HexapodParams().home_dynamic_angles(), 6).reshape(6, 3)
_KIN[:, 2] -= _KIN[:, 1]  # encoder (kinematic) angles of the thesis's home pose


def _tick(ctrl):
    """One walking tick of `ctrl` near the home pose with a tilted body (NumPy or traced)."""
    xp = jnp if isinstance(ctrl.body.k_height, jax.Array) else np
    meas = walking.Measurements(
        joint_angle=xp.asarray(_KIN.reshape(-1)),
        motor_angle=xp.asarray(_KIN.reshape(-1) - 0.01),
        gyro=xp.asarray([0.1, -0.05, 0.0]),
        roll_pitch=xp.asarray([0.03, -0.02]),
    )
    command = gait.gait_command(ctrl.gait, 0.1, 0.0, 0.0, xp=xp)
    return walking.walking_step(walking.init_walking(ctrl, xp), meas, command, ctrl, xp)[1]


def test_jit_traces_a_controllers_numbers():
    """``jax.jit(f)(ctrl)`` compiles once for every controller of one structure: the thesis's, a
    tuned set's and one with a changed gain give their own NumPy currents from the same trace."""
    traces = []

    @jax.jit
    def currents(ctrl):
        traces.append(1)  # a side effect: runs once per trace
        # inside the trace the parameters are tracers: building a group from them passes the checks
        doubled = dataclasses.replace(ctrl.walking, switching=ctrl.walking.switching * 2.0)
        return _tick(dataclasses.replace(ctrl, walking=doubled))

    thesis = walking.WalkingController()
    stiffer = dataclasses.replace(thesis, body=dataclasses.replace(thesis.body, k_roll_pitch=200.0))
    tuned = config.default_controller().controller
    outputs = [np.asarray(currents(c)) for c in (thesis, stiffer, tuned)]
    assert len(traces) == 1
    for c, out in zip((thesis, stiffer, tuned), outputs, strict=True):
        np.testing.assert_allclose(out, _tick(c), rtol=1e-9, atol=1e-12)
    assert np.abs(outputs[1] - outputs[0]).max() > 1e-3  # the gain is a number of the program
    with pytest.raises(ValueError, match="BodyControlParams.k_roll_pitch"):
        dataclasses.replace(thesis.body, k_roll_pitch=-1.0)  # concrete values are still checked
    # vmap over a batch of controllers: one trace more (a batched input), the same numbers
    batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), thesis, stiffer)
    np.testing.assert_allclose(np.asarray(jax.vmap(currents)(batch)), outputs[:2], rtol=1e-9, atol=1e-12)


def test_thesis_and_tuned_controllers_share_one_closed_loop_program():
    sim = HexapodSim()
    thesis, tuned = walking.WalkingController(), config.default_controller().controller
    walk._PROGRAMS.clear()  # a cache: counted from empty here
    ticks, robots = 3, 2
    bases = []
    for ctrl in (thesis, tuned):
        command = gait.gait_command(ctrl.gait, 0.1, 0.0, 0.0, xp=jnp)
        commands = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (ticks, robots, *x.shape)), command)
        cstate = jax.vmap(lambda _, c=ctrl: walking.init_walking(c, jnp))(jnp.arange(robots))
        state = sim.reset(jax.random.PRNGKey(0), robots)
        bases.append(np.asarray(walk.closed_loop_scan(sim, ctrl, state, cstate, commands).base))
    assert len(walk._PROGRAMS) == 1 and next(iter(walk._PROGRAMS.values()))._cache_size() == 1
    assert not np.array_equal(bases[0], bases[1])  # the two parameter sets act differently


REGISTRATION = """
import sys
from hexapod_mjx import params
from hexapod_mjx.controllers import walking
ctrl = walking.WalkingController()
assert "jax" not in sys.modules and walking.WalkingController in params._PENDING
import jax
assert jax.tree_util.all_leaves([ctrl])  # not yet: nothing has registered it
{trigger}
assert not params._PENDING and len(jax.tree_util.tree_leaves(ctrl)) == 45
print("ok")
"""


@pytest.mark.parametrize("trigger", ["params.register_pytrees()", "walking.WalkingParams()"])
def test_classes_defined_before_jax_register_later(trigger):
    """Without JAX loaded the classes wait; the JAX side's `register_pytrees` or the first
    parameter object built once JAX is loaded registers them."""
    script = REGISTRATION.format(trigger=trigger)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr
