"""The assembled-item hook (epcontrol.fem.contact): a penalty contact against a rigid plane is
summed into the residual and tangent by both assembler paths, its forces are the energy's
gradient and its tangent the forces' derivative (central differences), the model's
before_step renews its pairs, and a coupling outside the declared pattern is refused."""

import numpy as np
import pytest

from epcontrol.errors import InputError, NumericalError
from epcontrol.fem import mesh as meshes
from epcontrol.fem.assembly import Assembler
from epcontrol.fem.body import Body
from epcontrol.fem.contact import PairSet, PenaltyContact
from epcontrol.fem.materials import MooneyRivlin
from epcontrol.models.muscle_model import MuscleModel

L = 0.1  # m


class Wall(PenaltyContact):
    """The nodes at x = L against the rigid plane x = x0 (normal −x), stiffness k (N/m)."""

    name = "wall contact"

    def __init__(self, X, nodes, *, x0, k, dofs=None):
        super().__init__(X, search=1.0)
        self.nodes, self.x0, self.k = np.asarray(nodes), x0, k
        self._dofs = 3 * self.nodes[:, None] + np.arange(3) if dofs is None else dofs
        self.refreshed = 0
        self.refresh()

    @property
    def dofs(self):
        return self._dofs

    def refresh(self, u=None):
        x = self.positions(u)[self.nodes]
        c = np.column_stack([np.full(len(x), self.x0), x[:, 1], x[:, 2]])
        n = np.tile([-1.0, 0.0, 0.0], (len(x), 1))
        self._pairs = [PairSet(self.nodes, None, n, np.full(len(x), self.k), c)]
        self.refreshed += 1


def _body(**wall):
    m = meshes.bar(L, 0.01, 0.01, 4, 1, 1)
    body = Body(m)
    body.add_material(MooneyRivlin(c10=2500.0, c20=0.0, K=2.5e5), "all")
    end = np.asarray(m.node_sets["xmax"])
    wall = body.add_item(Wall(m.points, end, x0=L + 1e-3, **({"k": 50.0} | wall)))
    return body, wall, end


def _pushed(body, end):
    u = np.zeros((body.mesh.n_nodes, 3))
    u[:, 0] = 2e-3 * body.mesh.points[:, 0] / L  # the end 1 mm into the wall at L + 1 mm
    u[end, 1] += 1e-4 * np.arange(len(end))
    return u


def test_item_forces_and_tangent_by_finite_differences():
    body, wall, end = _body()
    u = _pushed(body, end)
    assert (wall.gaps(u) < 0).all()
    assert wall.gaps(u) == pytest.approx(-1e-3, rel=1e-12)
    f = wall.forces(u)
    r, c, v = wall.tangent(u)
    K = np.zeros((u.size, u.size))
    np.add.at(K, (r, c), v)
    rng = np.random.default_rng(0)
    du = rng.normal(scale=1e-7, size=u.size)
    dE = (wall.energy(u.ravel() + du) - wall.energy(u.ravel() - du)) / 2
    assert dE == pytest.approx(f @ du, rel=1e-8)
    df = (wall.forces(u.ravel() + du) - wall.forces(u.ravel() - du)) / 2
    assert np.abs(df - K @ du).max() <= 1e-9 * np.abs(K @ du).max()
    assert f[3 * end] == pytest.approx(50.0 * 1e-3)  # k·|g| pushes each end node back (−x·−1)


@pytest.mark.parametrize("compiled", [True, False])
def test_both_assembler_paths_sum_the_item(compiled):
    body, wall, end = _body()
    u = _pushed(body, end)
    plain = Body(body.mesh)
    plain.add_material(body.regions[0].material, "all")
    asm, asm0 = Assembler(body, compiled=compiled), Assembler(plain, compiled=compiled)
    f, K = asm.internal_forces(u, tangent=True)
    f0, K0 = asm0.internal_forces(u, tangent=True)
    assert np.array_equal(f, f0 + wall.forces(u))
    r, c, v = wall.tangent(u)
    Kc = np.zeros(K.shape)
    np.add.at(Kc, (r, c), v)
    assert np.abs((K - K0).toarray() - Kc).max() <= 1e-12 * np.abs(Kc).max()
    f_only, none = asm.internal_forces(u, tangent=False)
    assert none is None and np.array_equal(f_only, f)


def test_before_step_renews_the_pairs_and_a_static_solve_holds_the_wall():
    body, wall, end = _body(k=1e4)
    body.fix(body.mesh.node_sets["xmin"], (0, 1, 2))
    P = 0.005  # N per end node, towards the wall: free, the bar (EA/L ≈ 15 N/m) would go 1.3 mm
    body.add_nodal_force(end, [P, 0.0, 0.0])
    model = MuscleModel(body, {})
    n0 = wall.refreshed
    model.before_step()
    assert wall.refreshed == n0 + 1
    model.equilibrate(n_steps=2)
    g = wall.gaps(body.u)
    assert (g < 0).all() and (wall.k * -g).sum() < len(end) * P  # the wall takes part of the load
    assert body.u[end, 0] == pytest.approx(1e-3, abs=1e-5)  # the end stops at the wall


def test_a_coupling_outside_the_pattern_and_a_non_item_are_refused():
    body, wall, end = _body()
    body2 = Body(body.mesh)
    body2.add_material(body.regions[0].material, "all")
    # an item that declares no couplings and couples two nodes no element joins
    far = np.array([int(body.mesh.node_sets["xmin"][0]), int(end[0])])
    w2 = body2.add_item(Wall(body.mesh.points, far, x0=-1.0, k=1.0, dofs=np.zeros((0, 3), dtype=np.int64)))
    # node-on-node pairs across the bar, the first penetrating at rest: g = (x_a − x_b)·x̂ = −L
    w2._pairs = [w2._pairs[0]._replace(b=far[::-1].copy(), n=np.tile([1.0, 0.0, 0.0], (2, 1)))]
    u = np.zeros((body.mesh.n_nodes, 3))
    with pytest.raises(NumericalError, match="wall contact beyond the pattern"):
        body2.internal_forces(u, tangent=True)
    with pytest.raises(InputError, match="assembled item"):
        body2.add_item(object())
