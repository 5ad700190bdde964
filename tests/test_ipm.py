"""The batched JAX interior-point solver against IPOPT (the reference) on five-link gaits:
same objective and status, its KKT solve against a dense solve, a NaN guess isolated to its
own point, batch results independent of the batch."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hzdjax.collocation import GaitConfig, GaitProblem, generic_guess
from hzdjax.solver import Status, ipm, kkt
from hzdjax.solver.ipm import IpmOptions, IpmSolver

N_INTERVALS = 12  # as tests/test_gait.py: the compiled derivative blocks are shared (cache)
OBJ_RTOL = 1e-6  # the agreement target for the same local solution
FEAS_TOL = 1e-8
POINTS = [(0.4, 0.8), (0.3, 0.6)]


@pytest.fixture(scope="module")
def prob(fivelink, shared_problem):  # test_gait.py's: its IPOPT solver and guesses too
    return shared_problem(fivelink, N_INTERVALS)


@pytest.fixture(scope="module")
def batch(prob):
    P = np.stack([np.asarray(prob.targets(a, b)) for a, b in POINTS])
    Z0 = np.stack([generic_guess(prob, p) for p in P])
    bad = Z0[0].copy()
    bad[5] = np.nan  # a NaN in the guess: that point alone ends non-finite
    return np.concatenate([Z0, bad[None]]), np.concatenate([P, P[:1]])


@pytest.fixture(scope="module")
def ipm_solutions(prob, batch):
    solver = IpmSolver(prob.nlp, batch[1][0], IpmOptions(max_iter=200))
    return solver, solver.solve_batch(*batch)


@pytest.fixture(scope="module")
def ipopt_ref(prob, batch, shared_ipopt):
    return shared_ipopt(prob, batch[1][0])


@pytest.fixture(scope="module")
def ipopt_solutions(batch, ipopt_ref):
    return [ipopt_ref.solve(z, p) for z, p in zip(batch[0][:-1], batch[1][:-1], strict=True)]


def test_same_optimum_as_ipopt(ipm_solutions, ipopt_solutions):
    _, sols = ipm_solutions
    for ours, ref in zip(sols, ipopt_solutions, strict=False):
        assert ref.status == Status.CONVERGED
        assert ours.status == Status.CONVERGED, ours.message
        assert ours.max_violation <= FEAS_TOL
        assert abs(ours.objective - ref.objective) <= OBJ_RTOL * abs(ref.objective)
        assert ours.iterations < 200


def test_inertia_option_same_optimum_as_ipopt(prob, batch, ipopt_solutions):
    """IPOPT's inertia test (IpmOptions.inertia = "inertia") instead of the curvature test:
    the same optima, and the NaN point still isolated."""
    solver = IpmSolver(prob.nlp, batch[1][0], IpmOptions(max_iter=200, inertia="inertia"))
    sols = solver.solve_batch(*batch)
    assert_lapack_ordered(solver)
    for ours, ref in zip(sols, ipopt_solutions, strict=False):
        assert ours.status == Status.CONVERGED, ours.message
        assert ours.max_violation <= FEAS_TOL
        assert abs(ours.objective - ref.objective) <= OBJ_RTOL * abs(ref.objective)
    assert sols[-1].status == Status.NON_FINITE
    with pytest.raises(ValueError, match="inertia"):
        IpmOptions(inertia="eigen")


def assert_lapack_ordered(solver: IpmSolver) -> None:
    """Every program the solver compiled on this CPU makes its LAPACK calls one after the
    other (two at once can hang jaxlib 0.10's CPU runtime on a 2-core machine:
    hzdjax.xla_cpu); at least one program checked."""
    from hzdjax.xla_cpu import concurrent_lapack

    if jax.default_backend() != "cpu":
        return
    progs = list(solver.compiled_programs())
    assert progs, "no split programs compiled"
    for name, c in progs:
        assert concurrent_lapack(c.as_text()) == [], name


def test_solver_programs_make_lapack_calls_in_order(ipm_solutions):
    """The default solver's programs (forward elimination, curvature test) on this CPU:
    no two LAPACK calls that may run at once (the inertia test's and the two-ended
    elimination's programs are checked in their tests)."""
    assert_lapack_ordered(ipm_solutions[0])


def test_ipopt_converges_at_our_primal_dual_point(batch, ipm_solutions, ipopt_ref):
    """IPOPT started at our solution with our multipliers (its warm start, y0) converges
    there at once: ours is optimal by the reference's own test, its multipliers IPOPT's."""
    _, sols = ipm_solutions
    for ours, p in zip(sols[:-1], batch[1][:-1], strict=True):
        w = ipopt_ref.solve(ours.z, p, y0=ours.y)
        assert w.status == Status.CONVERGED, w.message
        assert w.iterations <= 3, w.iterations
        assert abs(w.objective - ours.objective) <= 1e-8 * abs(ours.objective)
        assert np.abs(w.y - ours.y).max() <= 1e-4 * np.abs(ours.y).max()


def test_nan_guess_is_isolated(ipm_solutions):
    _, sols = ipm_solutions
    assert sols[-1].status == Status.NON_FINITE
    assert all(s.status == Status.CONVERGED for s in sols[:-1])


def test_batch_independent(prob, batch, ipm_solutions):
    """A point solved alone (batch of one) gives the batch's answer: deterministic."""
    solver, sols = ipm_solutions
    one = solver.solve_batch(batch[0][1:2], batch[1][1:2], chunk=len(batch[0]))[0]
    assert one.iterations == sols[1].iterations
    np.testing.assert_allclose(one.z, sols[1].z, rtol=0, atol=1e-12)


def test_compile_in_thread(prob, batch, ipm_solutions):
    """compile_in_thread's waiter returns compile's times (the programs for these shapes,
    compiled by the fixture's solve: read from the solver, no new compilation), and raises
    what the thread raised (guesses of the wrong width); its ``lowered`` event is set in
    both cases (a caller waiting on it never hangs)."""
    solver, _ = ipm_solutions
    waiter = solver.compile_in_thread(*batch)
    waiter.before_guesses()  # the CPU backend: returns at once (the guesses overlap the tracing)
    assert waiter.lowered.wait(120)
    times = waiter()
    assert {"lower_s", "compile_s"} <= set(times)
    wrong = solver.compile_in_thread(np.zeros((len(batch[0]), prob.nlp.n + 1)), batch[1])
    assert wrong.lowered.wait(120)
    with pytest.raises(Exception):  # noqa: B017, PT011 (whatever tracing raises)
        wrong()


@pytest.mark.slow  # a non-default driver; ~90 s of compilation
def test_segmented_driver_same_iterates(prob, batch, ipm_solutions):
    """The one-program driver (the whole loop on the device, split=False) run 7 iterations
    at a time with a progress callback: the split driver's final iterates (the default,
    ipm_solutions), and the callback sees the iteration count grow by at most 7 a
    segment."""
    solver, sols = ipm_solutions
    assert solver.split
    one = IpmSolver(prob.nlp, batch[1][0], solver.options, split=False)
    seen = []
    st = one.solve_states(*batch, progress=lambda s: seen.append(int(s.it.max())), segment=7)
    assert seen[-1] == max(s.iterations for s in sols)
    steps = [b - a for a, b in zip([0] + seen, seen, strict=False)]
    assert all(0 < d <= 7 for d in steps[:-1]) and 0 <= steps[-1] <= 7  # last: the stop
    for b, ref in enumerate(solver.solutions(st)):
        assert ref.status == sols[b].status and ref.iterations == sols[b].iterations
        np.testing.assert_allclose(ref.z, sols[b].z, rtol=0, atol=1e-12)


def test_compile_with_options_and_without_unknown_ones():
    """_compile passes XLA options through, and compiles without them where this jaxlib
    does not know one (the tail batch's options, TAIL_COMPILER_OPTIONS)."""
    lo = jax.jit(lambda x: 2.0 * x).lower(jnp.ones(3))
    assert float(ipm._compile(lo, {"xla_gpu_autotune_level": 0})(jnp.ones(3))[0]) == 2.0
    with pytest.warns(RuntimeWarning, match="xla_no_such_option_anywhere"):
        assert float(ipm._compile(lo, {"xla_no_such_option_anywhere": 1})(jnp.ones(3))[0]) == 2.0
    assert ipm.TAIL_COMPILER_OPTIONS["gpu"] == {"xla_gpu_autotune_level": 0}


def test_solver_compiler_options_checked(prob, batch):
    """IpmSolver(compiler_options=...) takes a dict of XLA options (its programs' and, with
    the tail's own added, the tail's) and refuses anything else."""
    opts = {"xla_gpu_force_compilation_parallelism": 4}
    solver = IpmSolver(prob.nlp, batch[1][0], compiler_options=opts)
    assert solver.compiler_options == opts and solver.compiler_options is not opts
    assert IpmSolver(prob.nlp, batch[1][0]).compiler_options == {}
    with pytest.raises(ValueError, match="compiler_options"):
        IpmSolver(prob.nlp, batch[1][0], compiler_options=[("xla_gpu_autotune_level", 0)])


def test_tail_size_default(prob, batch, monkeypatch):
    """The default tail batch: none on a CPU or below 32 points; on an accelerator the
    power of two nearest B / 4 (121 -> 32, 666 -> 128); ``tail`` overrides it."""
    solver = IpmSolver(prob.nlp, batch[1][0])
    assert solver.tail_size(121) == 0  # this CPU
    monkeypatch.setattr(ipm.jax, "default_backend", lambda: "gpu")
    assert [solver.tail_size(B) for B in (31, 32, 64, 121, 666)] == [0, 8, 16, 32, 128]
    assert IpmSolver(prob.nlp, batch[1][0], tail=16).tail_size(121) == 16
    assert IpmSolver(prob.nlp, batch[1][0], tail=0).tail_size(121) == 0


# in the default run (~70 s of compilation): the compaction's movers are compiled in the
# tail's thread (IpmSolver._tail_programs), which nothing else on a CPU exercises
def test_tail_compaction_same_iterates(prob, batch, ipm_solutions, monkeypatch):
    """The split driver with a tail batch of two (IpmSolver(tail=2)): once the NaN point
    has stopped, the other two go on in a batch of two (gathered, solved, scattered back);
    the final iterates are the full batch's. The tail's programs compile after the chunk's
    (their gate, the GPU's order: TAIL_AFTER_CHUNK). The tail's programs compile with the GPU's
    tail options here too (on a CPU XLA ignores them)."""
    monkeypatch.setitem(ipm.TAIL_COMPILER_OPTIONS, jax.default_backend(),
                        ipm.TAIL_COMPILER_OPTIONS["gpu"])  # fmt: skip
    monkeypatch.setitem(ipm.TAIL_AFTER_CHUNK, jax.default_backend(), True)  # the GPU's order
    solver, sols = ipm_solutions
    tail = IpmSolver(prob.nlp, batch[1][0], solver.options, tail=2)
    assert tail.tail_size(len(batch[0])) == 2
    times = tail.compile(*batch, wait_tail=True)  # else no compaction until they are ready
    # the tail's XLA compiles waited for the chunk's own (lowered beside them, compiled after)
    assert times["tail"]["gate_wait_s"] >= 0 and times["tail"]["batch"] == 2
    st = tail.solve_states(*batch)
    it, k = tail.last_tail
    assert k == 2 and 0 < it < max(s.iterations for s in sols)
    assert tail.last_tail_programs == "ready"
    # XLA's memory analysis of both batches' programs: the states (start's output) and the
    # derivative blocks grow with the batch
    pm, B = tail.program_memory(), len(batch[0])
    pres = sorted(k.split("/")[1] for k in pm if k.startswith(f"{B}/pre"))
    assert pres and {f"{B}/start", f"{B}/step", "2/start", "2/step"} <= set(pm)
    assert pm[f"{B}/start"]["output"] > pm["2/start"]["output"] > 0
    assert pm[f"{B}/{pres[0]}"]["output"] > pm[f"2/{pres[0]}"]["output"] > 0
    for b, ref in enumerate(tail.solutions(st)):
        assert ref.status == sols[b].status and ref.iterations == sols[b].iterations
        np.testing.assert_allclose(ref.z, sols[b].z, rtol=0, atol=1e-12)
    # continuous batching (solve_stream, the same compiled programs): six points through
    # the three slots, the NaN point first (it stops at the start), each stopped point's
    # slot taking the next one, the last two in the tail batch: every point's result is
    # the full batch's
    order = [2, 0, 1, 0, 2, 1]
    Z6, P6 = batch[0][order], batch[1][order]
    seen = []
    got = tail.solve_stream(Z6, P6, batch=len(batch[0]), on_done=lambda i, s: seen.append(i))
    assert sorted(seen) == list(range(6)) and tail.last_tail is not None
    # where the stream's time went: an entry an iteration, its slots running (at most the
    # batch's, then the tail's); a point takes a step call an iteration and one more (the
    # call that finds it stopped: the NaN point's only one)
    sp = tail.last_stream
    assert sum(sp.running) == sum(s.iterations for s in got) + len(got)
    assert (sp.slots, sp.points, sp.tails) == (3, 6, ((tail.last_tail[0], 2),))
    t0 = sp.tails[0][0]
    assert len(sp.seconds) == len(sp.running) and max(sp.running) <= 3
    assert max(sp.running[t0:]) <= 2 and 0 < sp.queue_empty <= t0
    phases = sp.phases()
    assert phases[-1][0] == "tail 2" and sum(p[1] for p in phases) == len(sp.seconds)
    assert "tail 2" in sp.summary()
    for i, ref in zip(order, got, strict=True):
        assert ref.status == sols[i].status and ref.iterations == sols[i].iterations
        np.testing.assert_allclose(ref.z, sols[i].z, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="tail"):
        IpmSolver(prob.nlp, batch[1][0], solver.options, tail=-1)


def test_tail_of_the_tail_same_iterates(prob, batch, ipm_solutions, monkeypatch):
    """Two tail sizes (IpmSolver(tail=(2, 1))): once the NaN point has stopped the other two
    go on in a batch of two; once the quicker of them (0.25 m at 0.9 m/s: 12 iterations
    against 15) has stopped, the last goes on alone; each batch's programs compile after
    the one before's (the GPU's order); the final iterates are the full batch's, streamed
    too."""
    monkeypatch.setitem(ipm.TAIL_AFTER_CHUNK, jax.default_backend(), True)  # the GPU's order
    solver, _ = ipm_solutions
    Z0, P = batch
    p = np.asarray(prob.targets(0.25, 0.9))
    Zw, Pw = np.stack([generic_guess(prob, p), Z0[0], Z0[2]]), np.stack([p, P[0], P[2]])
    ref = solver.solve_batch(Zw, Pw)  # the full batch's programs (no tail on a CPU)
    assert ref[0].iterations < ref[1].iterations and ref[2].status == Status.NON_FINITE
    tail = IpmSolver(prob.nlp, P[0], solver.options, tail=(2, 1))
    assert tail.tail_sizes(3) == (2, 1) and tail.tail_sizes(2) == (1,)
    times = tail.compile(Zw, Pw, wait_tail=True)
    assert [t["batch"] for t in times["tails"]] == [2, 1] and times["tail"]["batch"] == 2
    got = tail.solutions(tail.solve_states(Zw, Pw))
    (i1, k1, b1), (i2, k2, b2) = tail.last_tails
    assert (k1, b1, k2, b2) == (2, 2, 1, 1) and i1 < i2 < ref[1].iterations
    assert tail.last_tail == (i1, k1)
    streamed = tail.solve_stream(Zw, Pw, batch=3)
    sp = tail.last_stream
    assert [T for _, T in sp.tails] == [2, 1] and sp.queue_empty == 0
    assert [p[0] for p in sp.phases()] == ["drain", "tail 2", "tail 1"]
    assert sum(sp.running) == sum(s.iterations for s in streamed) + 3
    for a, b, r in zip(got, streamed, ref, strict=True):
        for x in (a, b):
            assert x.status == r.status and x.iterations == r.iterations
            np.testing.assert_allclose(x.z, r.z, rtol=0, atol=1e-12)
    for bad in ((2, 2), (1, 2), (2.0,), True):
        with pytest.raises(ValueError, match="tail"):
            IpmSolver(prob.nlp, P[0], solver.options, tail=bad)


def test_stream_profile_phases():
    """StreamProfile's phases and line, with and without tails (a streamed sweep prints it:
    the quickstart's has none)."""
    sp = ipm.StreamProfile(4, 9, (1.0, 0.5, 0.5, 0.5, 0.25, 0.1), (4, 4, 4, 3, 2, 1), 2, (), 0.1)
    assert sp.phases() == [("full", 2, 1.5, 4.0), ("drain", 4, 1.35, 2.5)]
    assert sp.summary().startswith("stream of 9 points in 4 slots: full 2 it 1.5 s")
    sp = sp._replace(tails=((4, 2), (5, 1)))
    assert [(p[0], p[1]) for p in sp.phases()] == [
        ("full", 2), ("drain", 2), ("tail 2", 1), ("tail 1", 1)]  # fmt: skip
    assert "tail 1 1 it 0.1 s" in sp.summary()
    sp = sp._replace(queue_empty=0, tails=((0, 2),))  # no point waited; a tail at once
    assert [p[0] for p in sp.phases()] == ["tail 2"]


def test_polish_step_is_least_change_feasibility(prob, batch):
    """The feasibility polish (IpmOptions.polish): the step solves the linearised
    constraints J dz = -(c - s) on the equality rows, leaves the multipliers alone, and is
    the least-change such step in the (Sigma + 1) norm (orthogonal to J's null space)."""
    from hzdjax.solver import ipm

    nlp, P, _, _ = prob.nlp, *ipm.problem_data(prob.nlp)
    o = IpmOptions()
    z0, p = jnp.asarray(batch[0][0]), jnp.asarray(batch[1][0])

    @jax.jit
    def run(z0, p):
        st0 = ipm.init(nlp, P, z0, p, o)
        st, Ps, blk = ipm._prepare(nlp, P, st0, ipm.raw_blocks(nlp, p, st0), o)
        res = ipm._residuals(nlp, Ps, st, blk)
        d = ipm._direction(nlp, Ps, st, blk, res, st.mu, o, jnp.asarray(True))
        gl, gu, _, _ = ipm._gaps(Ps, st.z, st.s)
        return d, kkt.jac_vec(nlp, blk, d.dz), res.r_p, st.zL / gl + st.zU / gu, blk

    d, Jdz, r_p, Sz, blk = run(z0, p)
    eq = np.asarray(P.eq)
    assert bool(d.ok) and float(d.dw) == 0.0
    assert np.all(np.asarray(d.dy) == 0.0)
    r = np.asarray(r_p)[eq]
    np.testing.assert_allclose(np.asarray(Jdz)[eq], -r, rtol=0, atol=1e-6 * np.abs(r).max())
    # least change: (Sigma + 1) dz lies in the row space of J (= J^T lambda for some lambda)
    J = np.stack([np.asarray(kkt.jac_vec(nlp, blk, jnp.asarray(e))) for e in np.eye(nlp.n)], 1)
    g = (np.asarray(Sz) + 1.0) * np.asarray(d.dz)
    lam = np.linalg.lstsq(J.T, g, rcond=None)[0]
    assert np.abs(J.T @ lam - g).max() <= 1e-6 * np.abs(g).max()


@pytest.mark.parametrize("lu, elim", [("lapack", "forward"), ("blocked", "forward"),
                                      ("lapack", "two_ended")])  # fmt: skip
def test_kkt_solve_matches_dense(prob, batch, lu, elim):
    """The stage-by-stage factorisation and solve against a dense solve, with either LU of
    the stage pivots (blocked: hzdjax.solver.lu, the GPU's, here in Pallas's interpreter)
    and either elimination order (two-ended: the GPU's default)."""
    nlp = prob.nlp
    rng = np.random.default_rng(3)
    z = jnp.asarray(batch[0][0])
    y = jnp.asarray(rng.normal(size=nlp.m))
    blk = nlp.blocks_jit(z, y, 1.0, jnp.asarray(batch[1][0]), hessian=True)
    zd = jnp.asarray(rng.uniform(0.1, 1.0, nlp.n))
    dd = jnp.asarray(rng.uniform(1e-3, 1.0, nlp.m))
    K = kkt.dense(nlp, blk, zd, dd)
    assert np.abs(K - K.T).max() < 1e-10
    r = rng.normal(size=nlp.n + nlp.m)
    fac = kkt.factor(nlp, blk, zd, dd, lu=lu, elimination=elim)
    u = np.asarray(kkt.solve(nlp, blk, fac, jnp.asarray(r)))
    np.testing.assert_allclose(u, np.linalg.solve(K, r), rtol=0, atol=1e-8 * np.abs(u).max())


def _chain_nlp(K: int, seed: int = 0):
    """A small random StageNLP with K stages (nx 4, nlink 2, theta 1, ng 3, 3 stage and 2
    boundary rows), nonlinear in every argument."""
    from hzdjax.collocation.nlp import StageNLP

    rng = np.random.default_rng(seed)
    nx, nl, nt, ng, ncs = 4, 2, 1, 3, 3
    Wc = jnp.asarray(rng.normal(size=(ncs, nx + nl + nt)))
    Wb = jnp.asarray(rng.normal(size=(2, nx + ng)))

    def stage_fn(x, l, th, p, d):
        w = jnp.concatenate([x, l, th])
        return jnp.sum(jnp.sin(w) * w) + p[0] * d[0], jnp.tanh(Wc @ w) + 0.1 * w[:ncs] ** 2

    def bnd_fn(x0, g, p):
        w = jnp.concatenate([x0, g])
        return jnp.sum(w**2) * p[0], jnp.cos(Wb @ w)

    inf = np.full((K, ncs), np.inf)
    return StageNLP(K, nx, ng, nl, nt, (1, 2), stage_fn, bnd_fn, np.ones((K, 1)),
                    -inf, inf, np.zeros(2), np.zeros(2), -np.ones((K, nx)), np.ones((K, nx)),
                    -np.ones(ng), np.ones(ng))  # fmt: skip


@pytest.mark.parametrize("K, elim", [(1, "forward"), (3, "forward"), (1, "two_ended"),
                                     (2, "two_ended"), (5, "two_ended")])  # fmt: skip
def test_kkt_stage_counts_match_dense(K, elim):
    """The stage-by-stage factorisation at other stage counts than the gait's (one stage:
    first and last at once) solves the dense KKT system and counts its negative
    eigenvalues, with the Hessian indefinite and shifted; the two-ended elimination with
    no pair step (K = 1, 2: one or two middle stages) and with two (K = 5)."""
    nlp = _chain_nlp(K, seed=K)
    rng = np.random.default_rng(K)
    z = jnp.asarray(rng.normal(size=nlp.n) * 0.5)
    y = jnp.asarray(rng.normal(size=nlp.m) * 3.0)
    blk = nlp.blocks_jit(z, y, 1.0, jnp.asarray([0.7]), hessian=True)
    dd = jnp.asarray(rng.uniform(1e-3, 1.0, nlp.m))
    r = rng.normal(size=nlp.n + nlp.m)
    for shift in (0.0, 50.0):
        zd = jnp.asarray(rng.uniform(0.0, 1e-2, nlp.n) + shift)
        Kd = kkt.dense(nlp, blk, zd, dd)
        fac = kkt.factor(nlp, blk, zd, dd, inertia=True, elimination=elim)
        u = np.asarray(kkt.solve(nlp, blk, fac, jnp.asarray(r)))
        want = np.linalg.solve(Kd, r)
        np.testing.assert_allclose(u, want, rtol=0, atol=1e-9 * np.abs(want).max())
        assert int(fac.neg) == int(np.sum(np.linalg.eigvalsh(Kd) < 0))


def test_kkt_hessian_factor_and_pinned_reads(prob, batch):
    """StageBlocks.hs (the polish step's Hessian-free system without a zeroed copy of H):
    the factorisation, solve, product and inertia with hs = c equal those of the blocks
    with H and Hb multiplied by c. And the stage reads of H, Jc and Hb are pinned to their
    row-major layout in the lowered factorisation (kkt._pinned: else XLA's GPU layout
    assignment transposes the whole of H and Jc for the pivots' column-major LU)."""
    nlp = prob.nlp
    rng = np.random.default_rng(11)
    z = jnp.asarray(batch[0][0])
    y = jnp.asarray(rng.normal(size=nlp.m) * 10.0)
    blk = nlp.blocks_jit(z, y, 1.0, jnp.asarray(batch[1][0]), hessian=True)
    zd = jnp.asarray(rng.uniform(0.1, 1.0, nlp.n))
    dd = jnp.asarray(rng.uniform(1e-3, 1.0, nlp.m))
    r = jnp.asarray(rng.normal(size=nlp.n + nlp.m))
    for c in (0.0, 0.5):
        lazy = blk._replace(hs=jnp.asarray(c))
        copy = blk._replace(H=blk.H * c, Hb=blk.Hb * c)
        fl, fc = (kkt.factor(nlp, b, zd, dd, inertia=True) for b in (lazy, copy))
        assert int(fl.neg) == int(fc.neg)
        ul, uc = (np.asarray(kkt.solve(nlp, b, f, r)) for b, f in ((lazy, fl), (copy, fc)))
        np.testing.assert_allclose(ul, uc, rtol=0, atol=1e-10 * np.abs(uc).max())
        ml, mc = (np.asarray(kkt.matvec(nlp, b, zd, dd, r)) for b in (lazy, copy))
        np.testing.assert_allclose(ml, mc, rtol=0, atol=1e-12 * np.abs(mc).max())
    assert not np.allclose(kkt.matvec(nlp, blk, zd, dd, r), mc)  # the factor did act
    text = jax.jit(lambda b: kkt.factor(nlp, b, zd, dd)).lower(blk).as_text()
    assert text.count("LayoutConstraint") >= 3  # H_k, Jc_k, Hb (and the previous H_k)


def test_stage_index_batches_as_dynamic_slice():
    """kkt._index_along / _update_along (the stage loops' H[k], Jc[k] and factor stacks):
    under vmap, nested or not, with the index shared or per point, the plain dynamic
    index / update's values point by point; with the index shared by the batch the lowered
    program slices in place (no gather or scatter: XLA's GPU compiler copies a gather's
    whole operand first, benchmarks/README.md)."""
    rng = np.random.default_rng(0)
    A = jnp.asarray(rng.normal(size=(3, 4, 5, 2)))  # (batch, stage, ...)
    X = jnp.asarray(rng.normal(size=(3, 5, 2)))
    ks = jnp.asarray([2, 0, 3])
    idx, put = kkt._index_along(0), kkt._update_along(0)

    def loop(a, x):  # a scan over stages, as the factor's
        def body(c, k):
            return put(c, x * k, k), idx(a, k).sum()

        return jax.lax.scan(body, jnp.zeros_like(a), jnp.arange(a.shape[0]))

    got = jax.jit(jax.vmap(loop))(A, X)
    for b in range(3):
        want = (jnp.stack([X[b] * k for k in range(4)]), A[b].sum((1, 2)))
        for g, w in zip(got, want, strict=True):
            np.testing.assert_array_equal(g[b], w)
    nested = jax.vmap(jax.vmap(lambda a, k: idx(a, k), (None, 0)), (0, None))(A, ks)
    np.testing.assert_array_equal(nested, A[:, ks])  # per-point index: the gather
    np.testing.assert_array_equal(jax.vmap(idx, (None, 0))(A[0], ks), A[0][ks])
    np.testing.assert_array_equal(jax.vmap(put)(A, X, ks)[1, 0], X[1])  # ks[1] = 0
    np.testing.assert_array_equal(jax.vmap(put, (0, None, None))(A, X[0], 1)[2, 1], X[0])
    text = jax.jit(jax.vmap(jax.vmap(loop, (None, 0)), (0, None))).lower(A, X).as_text()
    assert "dynamic_slice" in text and "gather" not in text and "scatter" not in text


def test_kkt_inertia_matches_dense(prob, batch):
    """The negative eigenvalues counted by the factorisation (Schur pivots) are the dense
    KKT matrix's, with the Hessian as it is (indefinite at a random y) and shifted."""
    nlp = prob.nlp
    rng = np.random.default_rng(5)
    z = jnp.asarray(batch[0][0])
    y = jnp.asarray(rng.normal(size=nlp.m) * 10.0)
    blk = nlp.blocks_jit(z, y, 1.0, jnp.asarray(batch[1][0]), hessian=True)
    dd = jnp.asarray(rng.uniform(1e-3, 1.0, nlp.m))
    counts = []
    for shift in (0.0, 1e4):
        zd = jnp.asarray(rng.uniform(0.0, 1e-3, nlp.n) + shift)
        want = int(np.sum(np.linalg.eigvalsh(kkt.dense(nlp, blk, zd, dd)) < 0))
        assert int(kkt.factor(nlp, blk, zd, dd, inertia=True).neg) == want
        assert int(kkt.factor(nlp, blk, zd, dd).neg) == -1  # not counted by default
        counts.append(want)
    assert counts[0] > nlp.m == counts[1]  # wrong inertia unshifted; the shift corrects it


def _grid(prob, steps, speeds, max_iter):
    """A grid (steps x speeds) from the generic guess, ours in one batch -> (points, targets,
    guesses, our solutions, an IPOPT solver of the same NLP)."""
    from hzdjax.collocation import generic_guess_batch
    from hzdjax.sweep.backends import ipopt_solver

    pts = [(a, b) for a in steps for b in speeds]
    P = np.stack([np.asarray(prob.targets(a, b)) for a, b in pts])
    Z0 = generic_guess_batch(prob, P)
    ours = IpmSolver(prob.nlp, P[0], IpmOptions(max_iter=max_iter)).solve_batch(Z0, P)
    return pts, P, Z0, ours, ipopt_solver(prob, P[0], Z0[0])  # the module's, for its prob


@pytest.mark.slow
def test_grid_5x5_matches_ipopt(prob):
    """The 5 x 5 five-link grid (step 0.3-0.5 m x speed 0.5-0.8 m/s) in one batch: status
    agrees with IPOPT on >= 98 % of the points, objectives within 1e-6 where both converge,
    violation <= 1e-8 (about 6 min on a 2-core CPU, most of it compilation)."""
    _, P, Z0, ours, ref_solver = _grid(
        prob, np.linspace(0.3, 0.5, 5), np.linspace(0.5, 0.8, 5), 300
    )
    ref = [ref_solver.solve(z, p) for z, p in zip(Z0, P, strict=True)]
    agree = np.mean([o.status == r.status for o, r in zip(ours, ref, strict=True)])
    assert agree >= 0.98, [(o.status.word, r.status.word) for o, r in zip(ours, ref, strict=True)]
    for o, r in zip(ours, ref, strict=True):
        if o.status == r.status == Status.CONVERGED:
            assert o.max_violation <= FEAS_TOL
            assert abs(o.objective - r.objective) <= OBJ_RTOL * abs(r.objective)


@pytest.mark.slow
def test_digit_grid_3x3_matches_ipopt(digit):
    """The 3 x 3 Digit grid (step 0.15-0.45 m x speed 0.3-1.0 m/s, the corners and middles
    of the GPU benchmark's 11 x 11 grid), default NLP (objective scaled by the cost's
    OBJECTIVE_SCALE in both solvers), from the generic guess, ours in one batch, IPOPT from
    the same guesses (its default options here: perturb_always_cd, see IpoptOptions):
    status agrees on >= 98 % of the points, violation <= 1e-6, objective within 1e-6
    relative where both converge, but for at most one point of the nine where the two reach
    different local optima of this non-convex NLP: there each solver, started at the other's
    optimum, converges to it again (its objective within 1e-6). And IPOPT started at each of
    our solutions, primal and dual, converges there again (a check that ours is a local
    optimum by the reference's own test). One line a point as it is done, with -s.
    Measured 2026-12-21 (2-core Xeon, jax 0.10.2, IPOPT 3.11.9 + MUMPS): 9 / 9 converged in
    both; 8 objectives within 5.5e-8; at 0.15 m / 1.0 m/s IPOPT's optimum 0.0030765 is 1.2 %
    below ours (0.0031146), ours from it converged to it (12 iterations here, 48 min for
    this test and the 5 x 5 one with the default suite beside them), IPOPT from ours in 2
    (benchmarks/README.md: "IPOPT with perturb_always_cd")."""
    prob = GaitProblem(digit, GaitConfig(n_intervals=10))
    pts, P, Z0, ours, ref_solver = _grid(
        prob, np.linspace(0.15, 0.45, 3), np.linspace(0.3, 1.0, 3), 500
    )
    rows = []
    for (a, b), o, z0, p in zip(pts, ours, Z0, P, strict=True):
        r, w = ref_solver.solve(z0, p), ref_solver.solve(o.z, p, y0=o.y)
        print(f"{a:.3f} m {b:.3f} m/s: ours {o.status.word} {o.iterations} it "
              f"J {o.objective:.10g} viol {o.max_violation:.1e} | IPOPT {r.status.word} "
              f"{r.iterations} it J {r.objective:.10g} viol {r.max_violation:.1e} "
              f"{r.solve_time:.0f} s | IPOPT from ours {w.status.word} {w.iterations} it "
              f"J {w.objective:.10g}", flush=True)  # fmt: skip
        rows.append((o, r, w, p))
    assert np.mean([o.status == r.status for o, r, _, _ in rows]) >= 0.98
    apart = []  # both converged, at different local optima
    for o, r, w, p in rows:
        if o.status == r.status == Status.CONVERGED:
            assert o.max_violation <= 1e-6 and r.max_violation <= 1e-6
            if abs(o.objective - r.objective) > OBJ_RTOL * abs(r.objective):
                apart.append((o, r, p))
        if o.status == Status.CONVERGED:
            assert w.status == Status.CONVERGED, w.message
            assert abs(w.objective - o.objective) <= OBJ_RTOL * abs(o.objective)
    assert len(apart) <= 1, [(o.objective, r.objective) for o, r, _ in apart]
    # ours started at IPOPT's other optimum: a small barrier and bound push, as IPOPT's warm
    # start (WARM_START), so that it polishes the point rather than walking off it
    warm = IpmOptions(max_iter=200, mu_init=1e-8, bound_push=1e-10, bound_frac=1e-10)
    for _, r, p in apart:
        back = IpmSolver(prob.nlp, p, warm).solve(r.z, p)
        print(
            f"ours from IPOPT's optimum: {back.status.word} {back.iterations} it "
            f"J {back.objective:.10g} (IPOPT's {r.objective:.10g})",
            flush=True,
        )
        assert back.status == Status.CONVERGED and back.max_violation <= 1e-6
        assert abs(back.objective - r.objective) <= OBJ_RTOL * abs(r.objective)


@pytest.mark.slow  # ~130 s: the whole solve through Pallas's interpreter (kkt's test is quick)
def test_blocked_lu_same_solutions(prob, batch, ipm_solutions):
    """The solver with the blocked LU and block substitution of the stage pivots
    (IpmOptions.lu = "blocked", the GPU's option; here through Pallas's interpreter): the
    same statuses, iterations and solutions as with LAPACK's (the fixture's)."""
    _same_as_fixture(prob, batch, ipm_solutions, lu="blocked")


def _same_as_fixture(prob, batch, ipm_solutions, obj_rtol=None, **changes):
    """The fixture's batch solved again with its options changed by ``changes``: the same
    statuses, iterations and solutions (and objectives within ``obj_rtol``)."""
    import dataclasses

    solver, sols = ipm_solutions
    o = dataclasses.replace(solver.options, **changes)
    solver = IpmSolver(prob.nlp, batch[1][0], o)
    again = solver.solve_batch(*batch)
    assert_lapack_ordered(solver)
    for ours, ref in zip(again, sols, strict=True):
        assert ours.status == ref.status and ours.iterations == ref.iterations
        if ref.status == Status.CONVERGED:
            np.testing.assert_allclose(ours.z, ref.z, rtol=0, atol=1e-8 * np.abs(ref.z).max())
            if obj_rtol is not None:
                assert abs(ours.objective - ref.objective) <= obj_rtol * abs(ref.objective)


def test_two_ended_elimination_same_solutions(prob, batch, ipm_solutions):
    """The solver with the stage chain eliminated from both ends (IpmOptions.elimination =
    "two_ended", the GPU's default; "auto" is "forward" on this CPU): the same statuses,
    iterations and solutions as the forward elimination's (the fixture's)."""
    assert ipm_solutions[0].options.stage_elimination() == "forward"  # the fixture's, on a CPU
    _same_as_fixture(prob, batch, ipm_solutions, obj_rtol=1e-9, elimination="two_ended")


def test_elimination_option_errors():
    with pytest.raises(ValueError, match="IpmOptions.elimination: 'auto', 'forward' or "
                       "'two_ended', got 'backward'"):  # fmt: skip
        IpmOptions(elimination="backward")
    with pytest.raises(ValueError, match="'two_ended' takes lu 'lapack', got 'blocked'"):
        IpmOptions(elimination="two_ended", lu="blocked")
    assert IpmOptions(lu="blocked").stage_elimination() == "forward"
