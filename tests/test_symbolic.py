"""The symbolic multibody layer against Pinocchio, the oracle, on random states.

Every algorithm is built once as a CasADi SX function per robot and evaluated on 20 random
states; agreement is required to 1e-9 (absolute, or relative to the magnitude of the value
when it exceeds 1). Lie-group Jacobians are also checked against central finite differences.
"""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

import rh5opt.symbolic as S
from rh5opt import load_robot

N_STATES = 20
TOL = 1e-9
DATA = Path(__file__).parent / "data"
REFERENCES = {"local": pin.LOCAL, "world": pin.WORLD, "local_world_aligned": pin.LOCAL_WORLD_ALIGNED}


def _robots():
    yield "rh5-full", lambda: load_robot("rh5", variant="full").model
    yield "rh5-fixed-arms", lambda: load_robot("rh5", variant="fixed-arms").model
    yield "talos", lambda: _talos()
    yield "unaligned-prismatic", lambda: pin.buildModelFromUrdf(
        str(DATA / "unaligned_prismatic.urdf"), pin.JointModelFreeFlyer())


def _talos():
    import example_robot_data as erd
    return erd.load("talos").model


ROBOTS = dict(_robots())


def assert_close(actual, expected, tol=TOL, what=""):
    actual, expected = np.asarray(actual, float), np.asarray(expected, float)
    assert actual.shape == expected.shape, f"{what}: shape {actual.shape} != {expected.shape}"
    scale = np.maximum(1.0, np.abs(expected))
    err = np.max(np.abs(actual - expected) / scale) if actual.size else 0.0
    assert err <= tol, f"{what}: error {err:.3e} > {tol:.0e}"


def random_configuration(model: pin.Model, rng: np.random.Generator) -> np.ndarray:
    lo = np.where(np.isfinite(model.lowerPositionLimit), model.lowerPositionLimit, -1.0)
    hi = np.where(np.isfinite(model.upperPositionLimit), model.upperPositionLimit, 1.0)
    lo, hi = np.maximum(lo, -3.0), np.minimum(hi, 3.0)
    return pin.randomConfiguration(model, lo, hi)


@pytest.fixture(scope="module", params=list(ROBOTS))
def case(request):
    """(model, compiled SX functions, random states) for one robot."""
    model = ROBOTS[request.param]()
    fid = _end_frame(model)
    q, v, a = ca.SX.sym("q", model.nq), ca.SX.sym("v", model.nv), ca.SX.sym("a", model.nv)
    q1 = ca.SX.sym("q1", model.nq)
    fx = ca.SX.sym("fext", 6, model.njoints)
    fext = [None] + [fx[:, j] for j in range(1, model.njoints)]
    f = {
        "rnea": ca.Function("rnea", [q, v, a], [S.rnea(model, q, v, a)]),
        "rnea_fext": ca.Function("rnea_fext", [q, v, a, fx], [S.rnea(model, q, v, a, fext)]),
        "aba": ca.Function("aba", [q, v, a, fx], [S.aba(model, q, v, a, fext)]),
        "crba": ca.Function("crba", [q], [S.crba(model, q)]),
        "nle": ca.Function("nle", [q, v], [S.nonlinear_effects(model, q, v)]),
        "gravity": ca.Function("gravity", [q], [S.generalized_gravity(model, q)]),
        "com": ca.Function("com", [q, v], list(S.center_of_mass(model, q, v))),
        "hg": ca.Function("hg", [q, v], [S.centroidal_momentum(model, q, v)]),
        "integrate": ca.Function("integrate", [q, v], [S.integrate(model, q, v)]),
        "difference": ca.Function("difference", [q, q1], [S.difference(model, q, q1)]),
        "dint": ca.Function("dint", [q, v], [S.d_integrate(model, q, v, "q"),
                                              S.d_integrate(model, q, v, "v")]),
        "ddiff": ca.Function("ddiff", [q, q1], [S.d_difference(model, q, q1, "q0"),
                                                S.d_difference(model, q, q1, "q1")]),
        "placement": ca.Function("placement", [q], list(S.frame_placement(model, q, fid))),
    }
    for ref in REFERENCES:
        f["vel_" + ref] = ca.Function("v", [q, v], [S.frame_velocity(model, q, v, fid, ref)])
        f["acc_" + ref] = ca.Function("a", [q, v, a], [
            S.frame_acceleration(model, q, v, a, fid, ref),
            S.frame_acceleration(model, q, v, a, fid, ref, classical=True)])
        f["jac_" + ref] = ca.Function("J", [q], [S.frame_jacobian(model, q, fid, ref)])
    rng = np.random.default_rng(7)
    states = []
    for _ in range(N_STATES):
        states.append(dict(
            q=random_configuration(model, rng), q1=random_configuration(model, rng),
            v=rng.normal(size=model.nv), a=rng.normal(size=model.nv),
            fext=rng.normal(size=(6, model.njoints)) * 10,
        ))
    return model, fid, f, states


def _end_frame(model: pin.Model) -> int:
    """The frame deepest in the tree (longest support), to exercise long kinematic chains."""
    def depth(frame):
        j, d = frame.parentJoint, 0
        while j > 0:
            j, d = model.parents[j], d + 1
        return d
    return max(range(model.nframes), key=lambda i: (depth(model.frames[i]), i))


def _forces(model, fext):
    forces = pin.StdVec_Force()
    forces.append(pin.Force.Zero())
    for j in range(1, model.njoints):
        forces.append(pin.Force(fext[:3, j], fext[3:, j]))
    return forces


def test_dynamics_algorithms_equal_pinocchio(case):
    model, _, f, states = case
    data = model.createData()
    for s in states:
        q, v, a, fx = s["q"], s["v"], s["a"], s["fext"]
        fext = _forces(model, fx)
        assert_close(f["rnea"](q, v, a), pin.rnea(model, data, q, v, a)[:, None], what="rnea")
        assert_close(f["rnea_fext"](q, v, a, fx), pin.rnea(model, data, q, v, a, fext)[:, None],
                     what="rnea with fext")
        assert_close(f["aba"](q, v, a, fx), pin.aba(model, data, q, v, a, fext)[:, None],
                     what="aba with fext")
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        assert_close(f["crba"](q), M, what="crba")
        assert_close(f["nle"](q, v), pin.nonLinearEffects(model, data, q, v)[:, None], what="nle")
        assert_close(f["gravity"](q), pin.computeGeneralizedGravity(model, data, q)[:, None],
                     what="gravity")
        com, vcom = f["com"](q, v)
        pin.centerOfMass(model, data, q, v)
        assert_close(com, data.com[0][:, None], what="com")
        assert_close(vcom, data.vcom[0][:, None], what="vcom")
        hg = pin.computeCentroidalMomentum(model, data, q, v)
        assert_close(f["hg"](q, v), hg.vector[:, None], what="centroidal momentum")


def test_frame_quantities_equal_pinocchio(case):
    model, fid, f, states = case
    data = model.createData()
    for s in states:
        q, v, a = s["q"], s["v"], s["a"]
        pin.forwardKinematics(model, data, q, v, a)
        pin.updateFramePlacements(model, data)
        R, p = f["placement"](q)
        assert_close(R, data.oMf[fid].rotation, what="frame rotation")
        assert_close(p, data.oMf[fid].translation[:, None], what="frame translation")
        for ref, pref in REFERENCES.items():
            assert_close(f["vel_" + ref](q, v), pin.getFrameVelocity(model, data, fid, pref).vector[:, None],
                         what=f"frame velocity {ref}")
            spatial, classical = f["acc_" + ref](q, v, a)
            assert_close(spatial, pin.getFrameAcceleration(model, data, fid, pref).vector[:, None],
                         what=f"frame acceleration {ref}")
            assert_close(classical,
                         pin.getFrameClassicalAcceleration(model, data, fid, pref).vector[:, None],
                         what=f"classical acceleration {ref}")
            assert_close(f["jac_" + ref](q), pin.computeFrameJacobian(model, data, q, fid, pref),
                         what=f"frame jacobian {ref}")


def test_lie_group_operations_equal_pinocchio(case):
    model, _, f, states = case
    for s in states:
        q, q1, v = s["q"], s["q1"], s["v"]
        assert_close(f["integrate"](q, v), pin.integrate(model, q, v)[:, None], what="integrate")
        assert_close(f["difference"](q, q1), pin.difference(model, q, q1)[:, None], what="difference")
        Jq, Jv = f["dint"](q, v)
        assert_close(Jq, pin.dIntegrate(model, q, v, pin.ARG0), what="dIntegrate/dq")
        assert_close(Jv, pin.dIntegrate(model, q, v, pin.ARG1), what="dIntegrate/dv")
        J0, J1 = f["ddiff"](q, q1)
        assert_close(J0, pin.dDifference(model, q, q1, pin.ARG0), what="dDifference/dq0")
        assert_close(J1, pin.dDifference(model, q, q1, pin.ARG1), what="dDifference/dq1")


def test_lie_group_jacobians_match_finite_differences(case):
    """Central differences along tangent directions; truncation error ~h², so tol 1e-6."""
    model, _, f, states = case
    h = 1e-5
    integ = lambda q, v: np.asarray(f["integrate"](q, v)).ravel()
    diff = lambda q0, q1: np.asarray(f["difference"](q0, q1)).ravel()
    for s in states[:5]:
        q, q1, v = s["q"], s["q1"], s["v"]
        Jq, Jv = (np.asarray(J) for J in f["dint"](q, v))
        J0, J1 = (np.asarray(J) for J in f["ddiff"](q, q1))
        base = integ(q, v)
        fd_q, fd_v, fd_0, fd_1 = (np.zeros((model.nv, model.nv)) for _ in range(4))
        for i in range(model.nv):
            e = np.zeros(model.nv)
            e[i] = h
            fd_q[:, i] = (diff(base, integ(integ(q, e), v)) - diff(base, integ(integ(q, -e), v))) / (2 * h)
            fd_v[:, i] = (diff(base, integ(q, v + e)) - diff(base, integ(q, v - e))) / (2 * h)
            fd_0[:, i] = (diff(integ(q, e), q1) - diff(integ(q, -e), q1)) / (2 * h)
            fd_1[:, i] = (diff(q, integ(q1, e)) - diff(q, integ(q1, -e))) / (2 * h)
        assert_close(Jq, fd_q, 1e-6, "dIntegrate/dq vs FD")
        assert_close(Jv, fd_v, 1e-6, "dIntegrate/dv vs FD")
        assert_close(J0, fd_0, 1e-6, "dDifference/dq0 vs FD")
        assert_close(J1, fd_1, 1e-6, "dDifference/dq1 vs FD")


def test_numbers_in_numbers_out(case):
    """Numeric inputs run the same code on DM and return numpy arrays."""
    model, fid, f, states = case
    s = states[0]
    tau = S.rnea(model, s["q"], s["v"], s["a"])
    assert isinstance(tau, np.ndarray) and tau.shape == (model.nv,)
    assert_close(tau, np.asarray(f["rnea"](s["q"], s["v"], s["a"])).ravel(), 1e-12, "numeric rnea")
    R, p = S.frame_placement(model, s["q"], model.frames[fid].name)
    assert R.shape == (3, 3) and p.shape == (3,)


def test_graphs_stay_lean():
    """O(n) algorithms stay O(n): ABA and RNEA instruction counts grow linearly with nv
    (full RH5 has 1.8× the joints of fixed-arms; allow 2.5×) and stay far below a dense
    symbolic inverse."""
    counts = {}
    for variant in ("fixed-arms", "full"):
        model = load_robot("rh5", variant=variant).model
        q, v, a = ca.SX.sym("q", model.nq), ca.SX.sym("v", model.nv), ca.SX.sym("a", model.nv)
        counts[variant] = (
            ca.Function("r", [q, v, a], [S.rnea(model, q, v, a)]).n_instructions(),
            ca.Function("a", [q, v, a], [S.aba(model, q, v, a)]).n_instructions(),
        )
    for k in range(2):
        assert counts["full"][k] < 2.5 * counts["fixed-arms"][k], counts
    assert counts["fixed-arms"][1] < 20_000, counts


def test_bad_inputs_raise_clear_errors():
    model = load_robot("rh5", variant="fixed-arms").model
    q = pin.neutral(model)
    with pytest.raises(ValueError, match="FL_SupportCentre"):
        S.frame_placement(model, q, "FL_SupportCentre")
    with pytest.raises(ValueError, match="nq"):
        S.rnea(model, q[:-1], np.zeros(model.nv), np.zeros(model.nv))
    with pytest.raises(ValueError, match="reference"):
        S.frame_jacobian(model, q, "FL_SupportCenter", "global")


@pytest.mark.parametrize("theta", [0.0, 1e-6, 1e-4, 1.25e-4, 1e-3, 0.05, 0.0999, 0.1, 0.1001, 0.5, 2.0])
def test_exp_log_round_trip_and_derivatives_near_small_angles(theta):
    """log6(exp6(ν)) = ν with identity Jacobian, across the switch to the Taylor series.

    The closed forms of the exp/log coefficients cancel for small angles and their AD
    derivatives lose accuracy like ε/θ⁴ (80-380 % wrong at θ = 1e-4 before the switch moved
    to 0.1); both the values and the Jacobian must be exact to 1e-12 here.
    """
    from rh5opt.symbolic.spatial import exp3, exp6, log3, log6

    rng = np.random.default_rng(int(theta * 1e6) + 1)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    nu = np.concatenate([rng.normal(size=3) * 0.8, theta * axis])
    x = ca.SX.sym("x", 6)
    v, w = log6(exp6(x[:3], x[3:]))
    f = ca.Function("f", [x], [ca.vertcat(v, w), ca.jacobian(ca.vertcat(v, w), x)])
    value, jac = (np.asarray(o) for o in f(nu))
    assert_close(value.ravel(), nu, 1e-12, f"log6(exp6) at θ={theta}")
    assert_close(jac, np.eye(6), 1e-12, f"d log6(exp6)/dν at θ={theta}")
    r = ca.SX.sym("r", 3)
    g = ca.Function("g", [r], [ca.jacobian(log3(exp3(r)), r)])
    assert_close(np.asarray(g(nu[3:])), np.eye(3), 1e-12, f"d log3(exp3)/dw at θ={theta}")
