"""Benchmark the batched lumen SDF query: queries per second on a device.

    python scripts/bench_sdf.py --device cuda:0 --num-envs 4096 --num-points 280
    python scripts/bench_sdf.py --device cpu --num-envs 64 --num-points 280 --patients P01,P02
    python scripts/bench_sdf.py --device cpu --mesh tests/envs/data/carotid_open.json

`--mesh PATIENT.json` (a patient with a `wall_mesh`) instead compares the two ways of serving a
mesh wall, next to the analytic field of the same centerlines: the direct `wp.Mesh` query of
`kernels.sdf.mesh_sdf_eval`, and a grid of its values sampled trilinearly (`wp.Volume`, at each
`--grid-voxels` spacing). It reports accuracy against the float64 trimesh reference at random
points within 2 mm of the wall (p50 / p99 / max), the query cost per node (ns, the same points
for every option, at scale 1 and at random augmentation scales) and the memory of each.

Each env gets a random shipped patient and a random (width, height) scale in the augmentation
range. Its points sit inside the lumen near the centerlines, as device nodes do. Each run
reports the field build time, the candidate-list length per query (mean / p95 / max, the round
cones a query evaluates) and the timed launches. Success looks like a final line
"... M queries/s".
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import trimesh
import warp as wp

from envs.anatomy.mesh_walls import load_lumen_mesh, reference_signed_distance
from envs.anatomy.patients import list_patients, load_patient
from envs.anatomy.sdf import DEFAULT_BAND_MM, DEFAULT_SCALE_RANGE, build_sdf_field, candidate_counts
from envs.anatomy.vasculature import Vasculature
from kernels.sdf import sdf_query_kernel


@wp.kernel
def grid_query_kernel(
    volume: wp.uint64,
    points_mm: wp.array2d(dtype=wp.vec3),
    env_scale: wp.array(dtype=wp.vec2),
    distance_mm: wp.array2d(dtype=wp.float32),
    normal: wp.array2d(dtype=wp.vec3),
):
    """The grid option: trilinear distance and gradient at S^-1 p, scaled to first order."""
    env, i = wp.tid()
    s = env_scale[env]
    inv = wp.vec3(1.0 / s[0], 1.0 / s[0], 1.0 / s[1])
    uvw = wp.volume_world_to_index(volume, wp.cw_mul(points_mm[env, i], inv))
    gradient = wp.vec3()
    d0 = wp.volume_sample_grad_f(volume, uvw, wp.Volume.LINEAR, gradient)
    length = wp.length(gradient)
    scaled = wp.vec3(0.0, 0.0, 0.0)
    stretch = wp.float32(1.0)
    if length > 0.0:
        scaled = wp.cw_mul(gradient / length, inv)
        stretch = wp.length(scaled)
        scaled = scaled / stretch
    distance_mm[env, i] = d0 / stretch
    normal[env, i] = scaled


def lumen_points(vasculature: Vasculature, count: int, rng: np.random.Generator) -> np.ndarray:
    """`count` points inside the lumen: random centerline points offset by up to 0.9 radius."""
    points = np.concatenate([v.points_mm for v in vasculature.vessels.values()])
    radii = np.concatenate([v.radii_mm for v in vasculature.vessels.values()])
    pick = rng.integers(0, len(points), count)
    offset = rng.normal(size=(count, 3))
    offset *= (rng.uniform(0.0, 0.9, count) * radii[pick] / np.linalg.norm(offset, axis=1))[:, None]
    return points[pick] + offset


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default=None, help="Warp device (cpu, cuda:0; default: Warp's default)")
    parser.add_argument("--num-envs", type=int, default=1024)
    parser.add_argument("--num-points", type=int, default=280, help="points (device nodes) per env")
    parser.add_argument("--patients", default="all", help="comma-separated ids, or 'all' shipped patients")
    parser.add_argument("--repeats", type=int, default=20, help="timed launches")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--mesh", type=Path, default=None, help="patient JSON with a wall_mesh: mesh-wall options")
    parser.add_argument("--grid-voxels", default="0.5,0.25", help="grid spacings (mm) for --mesh")
    parser.add_argument("--accuracy-points", type=int, default=2000, help="points within 2 mm of the wall")
    parser.add_argument("--sim-steps", type=int, default=0, help="with --mesh: also time this many simulator steps")
    args = parser.parse_args(argv)
    wp.init()
    device = wp.get_device(args.device)
    if args.mesh is not None:
        return bench_mesh(args, device)
    ids = list_patients() if args.patients == "all" else args.patients.split(",")
    vasculatures = [load_patient(i) for i in ids]

    start = time.perf_counter()
    field = build_sdf_field(vasculatures, device=device)
    build_s = time.perf_counter() - start
    data = field.data
    mib = sum(a.nbytes for a in vars(data).values() if isinstance(a, np.ndarray)) / 2**20
    print(
        f"field: {len(ids)} patients, {len(data.segment_start)} segments, {mib:.0f} MiB, "
        f"built in {build_s:.1f} s"
    )

    rng = np.random.default_rng(args.seed)
    env_patient = rng.integers(0, len(ids), args.num_envs).astype(np.int32)
    env_scale = rng.uniform(*DEFAULT_SCALE_RANGE, size=(args.num_envs, 2))
    points = np.empty((args.num_envs, args.num_points, 3))
    counts = []
    for env in range(args.num_envs):
        local = lumen_points(vasculatures[env_patient[env]], args.num_points, rng)
        w, h = env_scale[env]
        points[env] = local * np.array([w, w, h])
        if env < 256:
            counts.append(candidate_counts(data, int(env_patient[env]), points[env], (w, h)))
    counts = np.concatenate(counts)
    print(
        f"candidates per query: mean {counts.mean():.1f}, p95 {np.percentile(counts, 95):.0f}, "
        f"max {counts.max()}"
    )

    with wp.ScopedDevice(device):
        wp_points = wp.array(points.astype(np.float32), dtype=wp.vec3)
        wp_patient = wp.array(env_patient, dtype=wp.int32)
        wp_scale = wp.array(env_scale.astype(np.float32), dtype=wp.vec2)
        distance = wp.empty(wp_points.shape, dtype=wp.float32)
        normal = wp.empty(wp_points.shape, dtype=wp.vec3)
        inputs = [field.field, wp_points, wp_patient, wp_scale]
        wp.launch(sdf_query_kernel, dim=wp_points.shape, inputs=inputs, outputs=[distance, normal])
        wp.synchronize_device(device)
        start = time.perf_counter()
        for _ in range(args.repeats):
            wp.launch(sdf_query_kernel, dim=wp_points.shape, inputs=inputs, outputs=[distance, normal])
        wp.synchronize_device(device)
        elapsed = (time.perf_counter() - start) / args.repeats
    inside = float((distance.numpy() < 0.0).mean())
    queries = args.num_envs * args.num_points
    print(
        f"{device}: {args.num_envs} envs x {args.num_points} points = {queries} queries in "
        f"{elapsed * 1e3:.3f} ms per launch ({inside:.1%} inside): {queries / elapsed / 1e6:.1f} M queries/s"
    )
    return 0


def timed_launch(kernel, inputs, shape, device, repeats: int) -> tuple[float, np.ndarray]:
    """Seconds per launch of `kernel` over `shape` points, and the distances of the last launch."""
    with wp.ScopedDevice(device):
        distance = wp.empty(shape, dtype=wp.float32)
        normal = wp.empty(shape, dtype=wp.vec3)
        wp.launch(kernel, dim=shape, inputs=inputs, outputs=[distance, normal])
        wp.synchronize_device(device)
        start = time.perf_counter()
        for _ in range(repeats):
            wp.launch(kernel, dim=shape, inputs=inputs, outputs=[distance, normal])
        wp.synchronize_device(device)
        return (time.perf_counter() - start) / repeats, distance.numpy().astype(np.float64)


def bench_mesh(args, device) -> int:
    """The mesh-wall comparison of the module docstring."""
    patient = Vasculature.load_json(args.mesh)
    lumen = load_lumen_mesh(patient, device=device)
    curves = Vasculature(patient.name, dict(patient.vessels), source=patient.source)
    rng = np.random.default_rng(args.seed)
    start = time.perf_counter()
    mesh_field = build_sdf_field([patient], device=device)
    mesh_build_s = time.perf_counter() - start
    analytic = build_sdf_field([curves], device=device)
    mesh_mib = (lumen.vertices.size * 4 + lumen.faces.size * 4) / 2**20
    print(
        f"mesh: {len(lumen.faces)} triangles, {lumen.num_caps} outlets capped, {mesh_mib:.2f} MiB of "
        f"vertices + indices (plus its BVH), field built in {mesh_build_s:.2f} s"
    )
    grids = {}
    for voxel in [float(v) for v in args.grid_voxels.split(",") if v]:
        start = time.perf_counter()
        grids[voxel] = grid_option(mesh_field, lumen, voxel, device)
        volume, grid_mib, voxels = grids[voxel]
        print(
            f"grid {voxel} mm: {voxels} voxels ({voxels * 4 / 2**20:.1f} MiB dense, {grid_mib:.1f} MiB as "
            f"wp.Volume), built in {time.perf_counter() - start:.1f} s from the mesh query"
        )
    options = {"analytic": None, "direct wp.Mesh": mesh_field, **{f"grid {v} mm": g[0] for v, g in grids.items()}}

    def evaluate(name, points: np.ndarray, scales: np.ndarray, repeats: int):
        """(seconds per launch, distances) of one option on (E, N, 3) scaled points."""
        with wp.ScopedDevice(device):
            p_wp = wp.array(points.astype(np.float32), dtype=wp.vec3)
            s_wp = wp.array(scales.astype(np.float32), dtype=wp.vec2)
            env_patient = wp.zeros(len(points), dtype=wp.int32)
        if name.startswith("grid"):
            return timed_launch(grid_query_kernel, [options[name].id, p_wp, s_wp], p_wp.shape, device, repeats)
        field = analytic if name == "analytic" else options[name]
        return timed_launch(sdf_query_kernel, [field.field, p_wp, env_patient, s_wp], p_wp.shape, device, repeats)

    # Accuracy at random points within 2 mm of the wall, unscaled and at one anisotropic scale.
    mesh = trimesh.Trimesh(lumen.vertices, lumen.faces, process=False)
    surface, face = trimesh.sample.sample_surface(mesh, args.accuracy_points, seed=args.seed)
    probe = surface + mesh.face_normals[face] * rng.uniform(-2.0, 2.0, len(surface))[:, None]
    for scale in ((1.0, 1.0), (1.3, 0.7)):
        factors = np.array([scale[0], scale[0], scale[1]])
        reference = reference_signed_distance(lumen.vertices * factors, lumen.faces, probe * factors)
        near = np.abs(reference) <= 2.0
        for name in options:
            if name == "analytic":
                continue
            _, values = evaluate(name, (probe * factors)[near][None], np.array([scale]), 1)
            error = np.abs(values[0] - reference[near])
            print(
                f"  accuracy {name}, scale {scale}: {near.sum()} points within 2 mm of the wall, |error| "
                f"p50 {np.median(error):.2e} p99 {np.percentile(error, 99):.2e} max {error.max():.2e} mm"
            )

    # Cost: E envs x N points, inside the lumen near the centerlines (as device nodes are), and
    # within 1 mm of the wall (the nodes the rod solver queries: its Lipschitz skip spares the rest).
    count = args.num_envs * args.num_points
    surface, face = trimesh.sample.sample_surface(mesh, count, seed=args.seed + 1)
    point_sets = {
        "lumen nodes": lumen_points(curves, count, rng),
        "within 1 mm of the wall": surface + mesh.face_normals[face] * rng.uniform(-1.0, 1.0, count)[:, None],
    }
    scale_sets = {
        "scale 1": np.ones((args.num_envs, 2)),
        "random scales": rng.uniform(*DEFAULT_SCALE_RANGE, (args.num_envs, 2)),
    }
    for set_name, points in point_sets.items():
        points = points.reshape(args.num_envs, args.num_points, 3)
        for label, scales in scale_sets.items():
            scaled = points * np.stack([scales[:, 0], scales[:, 0], scales[:, 1]], axis=1)[:, None, :]
            for name in options:
                seconds, _ = evaluate(name, scaled, scales, args.repeats)
                ns = seconds / count * 1e9
                print(f"  cost {device} {name}, {set_name}, {label}: {ns:.0f} ns per node ({count} nodes)")
    if args.sim_steps:
        bench_mesh_simulation(patient, curves, args, device)
    return 0


def bench_mesh_simulation(patient: Vasculature, curves: Vasculature, args, device) -> None:
    """Seconds per env step of the simulator in the mesh patient and in its analytic twin."""
    import torch

    from envs.simulation import BatchSimulator, EpisodeStart

    route = np.concatenate(
        [patient.vessels[patient.root].points_mm]
        + [patient.vessels[c].points_mm[1:] for c in patient.children(patient.root)[:1]]
    )
    for name, vasculature in (("analytic", curves), ("direct wp.Mesh", patient)):
        sim = BatchSimulator([vasculature], num_envs=args.num_envs, device=str(device))
        rng = np.random.default_rng(args.seed)
        starts = [
            EpisodeStart(0, float(w), float(h), route, 20.0, 40.0)
            for w, h in rng.uniform(*DEFAULT_SCALE_RANGE, (args.num_envs, 2))
        ]
        sim.reset(np.arange(args.num_envs), starts, None)
        push = torch.tensor([[5.0, 30.0]] * args.num_envs, dtype=torch.float64)
        turn = torch.tensor([[0.0, 3.0]] * args.num_envs, dtype=torch.float64)
        sim.step(push, turn, 0.1)
        start = time.perf_counter()
        for _ in range(args.sim_steps):
            sim.step(push, turn, 0.1)
        per_step = (time.perf_counter() - start) / args.sim_steps
        print(
            f"  simulator {device} {name}: {per_step * 1e3:.1f} ms per env step of 0.1 s ({args.num_envs} envs, "
            f"{args.sim_steps} steps), deepest penetration {float(sim.wall_penetration_mm().max()):.3f} mm"
        )


def grid_option(mesh_field, lumen, voxel_mm: float, device):
    """A `wp.Volume` of the mesh field's values at voxel corners over the mesh's box (+ the band).

    Returns the volume, its MiB and the voxel count of the dense box it was made from.
    """
    lo, hi = lumen.bounds_mm()
    lo, hi = lo - DEFAULT_BAND_MM, hi + DEFAULT_BAND_MM
    counts = np.ceil((hi - lo) / voxel_mm).astype(int) + 1
    axes = [lo[k] + voxel_mm * np.arange(counts[k]) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    values = np.empty(len(grid), np.float32)
    for i in range(0, len(grid), 1 << 20):
        values[i : i + (1 << 20)], _ = mesh_field.query(grid[i : i + (1 << 20)], 0, (1.0, 1.0))
    volume = wp.Volume.load_from_numpy(
        values.reshape(*counts), min_world=tuple(lo), voxel_size=voxel_mm, bg_value=DEFAULT_BAND_MM, device=device
    )
    return volume, volume.array().shape[0] / 2**20, len(grid)  # a uint8 buffer


if __name__ == "__main__":
    raise SystemExit(main())
