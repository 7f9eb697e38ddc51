"""The sampler: the scene contraction, the samples behind the box, the occupancy grid over contracted
space and the occupied box that narrows the slots."""

from __future__ import annotations

import math

import pytest
import torch

from rtrf.contraction import CONTRACTED_EXTENT, contract, uncontract
from rtrf.occupancy import OccupancyGrid
from rtrf.rays import Rays
from rtrf.sampling import Sampler

EPS32 = torch.finfo(torch.float32).eps
BOX = torch.tensor([[-1.0, -2.0, -0.5], [1.0, 2.0, 0.5]])


def _points(n: int, scale: float, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(n, 3, generator=g) * 2 - 1) * scale


def test_contraction_is_the_identity_inside_the_box():
    x = _points(10000, 1.0)
    x[:3] = torch.tensor([[1.0, -1.0, 1.0], [0.0, 0.0, 0.0], [-1.0, 0.3, 0.2]])  # faces, corner, centre
    assert torch.equal(contract(x), x)  # the inside branch returns its input untouched


def test_contraction_is_bounded_and_finite_everywhere():
    for scale in (1.5, 10.0, 1e3, 1e6, 1e30):
        c = contract(_points(5000, scale, seed=int(math.log10(scale))))
        assert bool(torch.isfinite(c).all())
        # |c| = 2 - 1/s < 2 exactly; in float32 it rounds to 2 once 1/s < eps (s > 2^23)
        norm = c.abs().amax(-1)
        assert float(norm.max()) <= CONTRACTED_EXTENT
        if scale <= 1e6:
            assert float(norm.max()) < CONTRACTED_EXTENT


def test_contraction_is_continuous_across_the_border():
    """Just outside the box, contract(x) - x = -((s - 1)^2 / s^2) x with s = |x|_inf: the gap closes
    quadratically as s -> 1 (rounding adds a few eps of |x| ~ 1)."""
    direction = _points(2000, 1.0, seed=3)
    direction = direction / direction.abs().amax(-1, keepdim=True)  # on the box's surface, |d|_inf = 1
    for gap in (1e-1, 1e-2, 1e-3):
        x = direction * (1 + gap)
        err = (contract(x) - x).abs().amax(-1)
        bound = gap**2 / (1 + gap) + 4 * EPS32 * (1 + gap)
        assert float(err.max()) <= bound


def test_uncontract_inverts_contract():
    """Relative error of the round trip: the inverse's 1 / (2 - u) amplifies u's rounding (eps) by s,
    so |x'- x| / |x| <= a few eps times s (s = |x|_inf <= 100 here)."""
    x = _points(5000, 100.0, seed=4)
    s = x.abs().amax(-1)
    err = (uncontract(contract(x)) - x).abs().amax(-1) / s
    assert bool((err <= 8 * EPS32 * s.clamp(min=1)).all())


def test_outer_samples_tile_the_ray_behind_the_box_in_increasing_distance():
    o = torch.tensor([[0.0, -6.0, 0.0], [3.0, 3.0, 3.0]])  # through the box; past it
    d = torch.nn.functional.normalize(torch.tensor([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]), dim=-1)
    far = 50.0
    sampler = Sampler(0.1, outer_samples=16)
    sl = sampler.slots(Rays.make(o, d, 0.0, far), BOX)
    t_exit = 8.0  # the first ray leaves the box at y = 2
    for i in range(2):
        t = sl.t[i][sl.valid[i]]
        assert bool((t[1:] > t[:-1]).all())
        assert float(t.max()) < far
    inner = int((sl.t[0] < t_exit).sum())
    assert inner == 40  # 4 units of box at step 0.1
    outer_delta = sl.delta[0, -16:]
    # the outer bins cover [t_exit, far] exactly; each sample lies in its bin
    assert math.isclose(float(outer_delta.sum()), far - t_exit, rel_tol=1e-5)
    assert float(sl.t[0, -16]) > t_exit
    assert int(sl.valid[1, :-16].sum()) == 0 and bool(sl.valid[1, -16:].all())  # a miss: outer slots only


def test_a_bounded_sampler_stays_inside_the_box():
    o, d = torch.tensor([[0.0, -6.0, 0.0]]), torch.tensor([[0.0, 1.0, 0.0]])
    s = Sampler(0.1).sample(Rays.make(o, d, 0.0, 50.0), BOX)
    assert float(s.xyz[:, 1].abs().max()) <= 2.0


def test_the_contracted_occupancy_grid_marks_space_outside_the_box():
    """A shell of density at |x|_inf = 4 box half-sizes: the contracted grid marks cells there and
    none in the box; a grid over the box sees nothing of it."""
    centre, half = (BOX[0] + BOX[1]) / 2, (BOX[1] - BOX[0]) / 2

    def shell(x: torch.Tensor) -> torch.Tensor:
        s = ((x - centre) / half).abs().amax(-1)
        return torch.where((s > 3.0) & (s < 5.0), 100.0, 0.0)

    grid = OccupancyGrid(BOX, [32, 32, 32], outer_samples=16)
    frac = grid.update(shell, 0.05, 1e-3, generator=torch.Generator().manual_seed(0))
    assert 0 < frac < 1
    pts = centre + half * torch.tensor([[4.0, 0.0, 0.0], [0.0, -4.0, 0.0], [0.0, 0.0, 0.0], [0.5, 0.5, 0.5]])
    assert grid.query(pts).tolist() == [True, True, False, False]
    bounded = OccupancyGrid(BOX, [32, 32, 32])
    assert bounded.update(shell, 0.05, 1e-3, generator=torch.Generator().manual_seed(0)) == 0.0


def test_a_refined_contracted_grid_keeps_the_shell_outside_the_box_and_nothing_new():
    """The contracted grid of the shell at 4 box half-sizes, refined: twice the cells per axis, a
    subset of the coarse grid's space that still marks the shell's points and not the box."""
    centre, half = (BOX[0] + BOX[1]) / 2, (BOX[1] - BOX[0]) / 2

    def shell(x: torch.Tensor) -> torch.Tensor:
        s = ((x - centre) / half).abs().amax(-1)
        return torch.where((s > 3.0) & (s < 5.0), 100.0, 0.0)

    grid = OccupancyGrid(BOX, [16, 16, 16], outer_samples=16)
    grid.update(shell, 0.05, 1e-3, generator=torch.Generator().manual_seed(0))
    fine = grid.refined(shell, 0.05, 1e-3)
    under = grid.occupied.repeat_interleave(2, 0).repeat_interleave(2, 1).repeat_interleave(2, 2)
    assert list(fine.occupied.shape) == [32, 32, 32] and fine.contracted
    assert not bool((fine.occupied & ~under).any()) and int(fine.occupied.sum()) < int(under.sum())
    pts = centre + half * torch.tensor([[4.0, 0.0, 0.0], [0.0, -4.0, 0.0], [0.0, 0.0, 0.0], [0.5, 0.5, 0.5]])
    assert fine.query(pts).tolist() == [True, True, False, False]


def test_the_occupied_box_narrows_the_slots_without_moving_a_sample():
    """With cells occupied only in one corner region, the sampler lays out slots across that region
    alone: every sample it keeps sits exactly where the sampler without the grid puts one (the same
    lattice t_near + (k + 1/2) step), and it keeps the same samples there."""
    grid = OccupancyGrid(BOX, [10, 20, 5])
    grid.occupied.zero_()
    grid.occupied[2:5, 8:15, 1:4] = True
    box = grid.occupied_box()
    size = BOX[1] - BOX[0]
    assert torch.allclose(box, BOX[0] + torch.tensor([[0.2, 0.4, 0.2], [0.5, 0.75, 0.8]]) * size)
    g = torch.Generator().manual_seed(7)
    o = torch.tensor([0.0, 0.0, 3.0]) + torch.randn(500, 3, generator=g) * 0.3
    d = torch.nn.functional.normalize(torch.randn(500, 3, generator=g) * 0.4 + torch.tensor([0.0, 0.0, -1.0]), dim=-1)
    rays = Rays.make(o, d)
    narrow = Sampler(0.02, occupancy=grid).sample(rays, BOX)
    everywhere = Sampler(0.02).sample(rays, BOX)
    inside = grid.query(everywhere.xyz)
    assert narrow.ray.numel() == int(inside.sum()) > 0
    key = lambda s: (s.ray * 10**6 + torch.round(s.distance / 0.02 * 2).long()).sort().values  # noqa: E731
    assert torch.equal(key(narrow), key(everywhere.subset(inside)))
    assert narrow.n_slots < everywhere.n_slots
    empty = OccupancyGrid(BOX, [4, 4, 4])
    empty.occupied.zero_()
    assert empty.occupied_box() is None and Sampler(0.02, occupancy=empty).sample(rays, BOX).ray.numel() == 0


def test_an_untrained_field_leaves_the_box_empty_and_the_box_fraction_says_so():
    """A faint uniform density (an untrained field's, sigma 1e-3 per unit) is below the alpha
    threshold at the box's step but above it far out, where the outer samples' segments are long
    (s^2 half-sizes / outer_samples): the grid's occupied fraction is then all outside, and
    `box_fraction`, what the trainer's guard reads, is 0."""
    grid = OccupancyGrid(BOX, [32, 32, 32], outer_samples=16)
    frac = grid.update(
        lambda x: torch.full((x.shape[0],), 1e-3), 0.05, 1e-3, generator=torch.Generator().manual_seed(0)
    )
    assert frac > 0.1 and grid.box_fraction() == 0.0
    centre, half = (BOX[0] + BOX[1]) / 2, (BOX[1] - BOX[0]) / 2
    pts = centre + half * torch.tensor([[0.5, 0.0, 0.0], [1.5, 0.0, 0.0], [40.0, 0.0, 0.0]])
    spacing = grid.spacing(pts, 0.05)
    h = float(half.mean())
    assert spacing.tolist() == pytest.approx([0.05, max(0.05, 1.5**2 * h / 16), 40.0**2 * h / 16], rel=1e-6)
    full = OccupancyGrid(BOX, [8, 8, 8], outer_samples=16)
    assert full.box_fraction() == 1.0


def test_a_field_that_faded_almost_everywhere_keeps_its_denser_cells():
    """A few cells above the threshold and a faint gradient of density elsewhere (a fading field):
    the update keeps the cells above the box's mean alpha, not only the few, so the sampler still
    reaches the field where it can recover; a field with no cell above the threshold marks nothing
    (the trainer then skips the update)."""
    box = torch.tensor([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])

    def fading(x: torch.Tensor) -> torch.Tensor:
        faint = 0.05 * x[:, 0]  # alpha ~ 5e-4 x at step 0.01, below 1e-3
        return torch.where((x - 0.9).abs().amax(-1) < 0.05, 10.0, faint)

    grid = OccupancyGrid(box, [20, 20, 20])
    frac = grid.update(fading, 0.01, 1e-3, radius=0, generator=torch.Generator().manual_seed(0))
    # mean alpha: 2.5e-4 from the gradient plus 8 bright cells' 0.095 / 8000, 3.4e-4 in all, so the
    # cells with 5e-4 x above it (x > 0.69, about 31 % of them) stay; the threshold alone keeps 8 (0.1 %)
    assert 0.2 < frac < 0.45
    assert grid.query(torch.tensor([[0.95, 0.5, 0.5], [0.05, 0.5, 0.5]])).tolist() == [True, False]
    faint = OccupancyGrid(box, [20, 20, 20])
    assert faint.update(lambda x: 1e-3 * x[:, 0], 0.01, 1e-3, generator=torch.Generator().manual_seed(0)) == 0.0


def test_the_remembered_dilation_follows_every_change_of_the_cells():
    """`dilated` is computed once per grid state: asked again it is the same grid; after the cells
    change in place, are replaced, or another radius is asked for, it is computed afresh."""
    grid = OccupancyGrid(BOX, [6, 6, 6])
    grid.occupied.zero_()
    grid.occupied[0, 0, 0] = True
    first = grid.dilated(1)
    assert grid.dilated(1) is first and int(first.occupied.sum()) == 8
    grid.occupied[5, 5, 5] = True  # in place
    assert int(grid.dilated(1).occupied.sum()) == 16
    assert int(grid.dilated(2).occupied.sum()) == 2 * 27
    grid.occupied = torch.zeros(6, 6, 6, dtype=torch.bool)  # replaced
    assert int(grid.dilated(1).occupied.sum()) == 0


def test_the_box_slots_give_the_dense_layout_slot_for_slot():
    """`BoxSlots.at` computes a slot's distance and validity per ray with the dense layout's own
    arithmetic, so they agree exactly, jittered or not, with an occupied box narrowing the slots;
    a slot at or past the layout's width holds no sample."""
    grid = OccupancyGrid(BOX, [10, 20, 5])
    grid.occupied.zero_()
    grid.occupied[2:7, 3:15, 1:4] = True
    g = torch.Generator().manual_seed(5)
    o = torch.tensor([0.0, 0.0, 3.0]) + torch.randn(300, 3, generator=g) * 0.5
    d = torch.nn.functional.normalize(torch.randn(300, 3, generator=g) * 0.5 + torch.tensor([0.0, 0.0, -1.0]), dim=-1)
    rays = Rays.make(o, d)
    samplers = (
        lambda: Sampler(0.03, occupancy=grid),
        lambda: Sampler(0.03).jittered(torch.Generator().manual_seed(1)),  # the same draws each time
    )
    for make in samplers:
        box, dense = make().box_slots(rays, BOX), make().slots(rays, BOX)
        assert dense.width == box.width
        rows = torch.randint(0, 300, (400,), generator=g)
        slot = torch.randint(0, box.width, (400, 4), generator=g)
        for a, b in zip(box.at(rows, slot), dense.at(rows, slot)):
            assert torch.equal(a, b)
        assert not bool(box.at(rows, slot + box.width)[2].any())


def test_the_dilated_grid_marks_every_cell_within_its_radius_and_the_query_follows_the_cells():
    """One occupied cell dilated by 2 gives the 5 x 5 x 5 cube of cells around it (cut at the grid's
    faces) and nothing else; `query` is the occupied cell under each point with points outside the
    box empty, `lookup` the nearest cell's for any point."""
    grid = OccupancyGrid(BOX, [10, 12, 8])
    grid.occupied.zero_()
    grid.occupied[1, 6, 7] = True
    near = grid.dilated(2).occupied
    expected = torch.zeros_like(near)
    expected[0:4, 4:9, 5:8] = True
    assert torch.equal(near, expected)
    size = BOX[1] - BOX[0]
    centre = BOX[0] + (torch.tensor([1.0, 6.0, 7.0]) + 0.5) / torch.tensor([10.0, 12.0, 8.0]) * size
    outside = centre + torch.tensor([0.0, 0.0, 1.0]) * size  # beyond the top face, above the occupied cell
    pts = torch.stack([centre, centre + size / torch.tensor([10.0, 12.0, 8.0]), outside])
    assert grid.query(pts).tolist() == [True, False, False]
    assert grid.lookup(pts).tolist() == [True, False, True]
    nan = torch.tensor([[float("nan"), 0.0, 0.0], [float("inf"), -float("inf"), 0.0]])
    assert grid.query(nan).tolist() == [False, False] and grid.lookup(nan).shape == (2,)
    g = torch.Generator().manual_seed(3)
    grid.occupied = torch.rand(10, 12, 8, generator=g) > 0.5
    x = BOX[0] + (torch.rand(20000, 3, generator=g) * 1.4 - 0.2) * size
    cells = (x - BOX[0]) / size * torch.tensor([10.0, 12.0, 8.0])  # each point in cells, float64 below
    # a point within 1e-4 cells of a face may round to either side (float32 cells of ulp <= 1e-6)
    clear = ((cells.double() - cells.double().round()).abs() > 1e-4).all(-1)
    ijk = cells.floor().long()
    inside = ((ijk >= 0) & (ijk < torch.tensor([10, 12, 8]))).all(-1)
    ijk = torch.minimum(ijk.clamp(min=0), torch.tensor([9, 11, 7]))
    expected_q = grid.occupied[ijk[:, 0], ijk[:, 1], ijk[:, 2]] & inside
    assert clear.float().mean() > 0.99 and torch.equal(grid.query(x)[clear], expected_q[clear])
