"""The dropped objects: a wooden cube and the triangular prism made by cutting it in half along a face diagonal.

Body frames sit at the centre of mass on principal axes, so PyBullet's base pose is the object's centre:
- cube: axes along the edges.
- prism: z along the prism's length (the edge that was the cube's), x along the bisector of the right-angled edge,
  y across it. The two triangular end faces (normals ±z) are parallel and `size_m` apart: the gripper pinches those.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ObjectGeometry:
    """Geometry and mass properties of a rigid object in its body frame.

    Attributes:
        vertices_m: (V, 3) vertices (convex).
        triangles: (F, 3) vertex indices, counter-clockwise seen from outside.
        mass_kg: mass.
        inertia_diag_kg_m2: (3,) principal moments about the centre of mass (body axes).
        grasp_width_m: distance between the two faces the gripper pinches.
        held_rotation: (3, 3) orientation of the body frame in the gripper's pinch frame (x along the finger axis,
            z up, y completing), so that the pinched faces face the fingers and a flat face faces the table.
    """

    vertices_m: np.ndarray
    triangles: np.ndarray
    mass_kg: float
    inertia_diag_kg_m2: np.ndarray
    grasp_width_m: float
    held_rotation: np.ndarray

    def lowest_point_below_centre_m(self, R_world_body: np.ndarray) -> float:
        """Depth of the lowest vertex under the centre of mass for body orientation `R_world_body` (m, >= 0)."""
        return float(-(self.vertices_m @ R_world_body.T)[:, 2].min())


def _convex_triangles(vertices: np.ndarray) -> np.ndarray:
    """Outward-facing triangles of the convex hull of `vertices` (scipy's Qhull)."""
    from scipy.spatial import ConvexHull

    hull = ConvexHull(vertices)
    tris = []
    for simplex, eq in zip(hull.simplices, hull.equations):
        a, b, c = vertices[simplex]
        if np.dot(np.cross(b - a, c - a), eq[:3]) < 0:
            simplex = simplex[[0, 2, 1]]
        tris.append(simplex)
    return np.asarray(tris, dtype=int)


def cube_geometry(size_m: float, density_kg_m3: float) -> ObjectGeometry:
    h = size_m / 2.0
    verts = np.array([[sx * h, sy * h, sz * h] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    mass = density_kg_m3 * size_m ** 3
    inertia = np.full(3, mass * size_m ** 2 / 6.0)
    return ObjectGeometry(verts, _convex_triangles(verts), mass, inertia, size_m, np.eye(3))


def triangle_second_moment(vertices_2d: np.ndarray) -> np.ndarray:
    """(2, 2) area second moment ∫ r r^T dA of a triangle about its centroid (m^4)."""
    v = np.asarray(vertices_2d, dtype=float)
    c = v.mean(axis=0)
    d = v - c
    e1, e2 = v[1] - v[0], v[2] - v[0]
    area = 0.5 * abs(e1[0] * e2[1] - e1[1] * e2[0])
    return area / 12.0 * (d.T @ d)


def prism_geometry(size_m: float, density_kg_m3: float) -> ObjectGeometry:
    """Half of a cube of edge `size_m`: a right isosceles triangle (legs `size_m`) extruded by `size_m`."""
    s = size_m
    leg = s / np.sqrt(2.0)
    tri = np.array([[0.0, 0.0], [leg, leg], [leg, -leg]])  # right angle at the origin, bisector along +x
    tri -= tri.mean(axis=0)
    verts = np.array([[x, y, z] for z in (-s / 2, s / 2) for x, y in tri])
    area = 0.5 * s * s
    mass = density_kg_m3 * area * s
    J = triangle_second_moment(tri)  # diagonal in this frame by symmetry
    rho_l = density_kg_m3 * s
    ixx = rho_l * J[1, 1] + mass * s ** 2 / 12.0
    iyy = rho_l * J[0, 0] + mass * s ** 2 / 12.0
    izz = rho_l * (J[0, 0] + J[1, 1])
    # Held with the length axis along the fingers, one leg face down: body z -> pinch x, and the bisector turned
    # 45 degrees from the vertical so that the leg from the right angle lies flat.
    c = np.cos(np.radians(135.0))
    sn = np.sin(np.radians(135.0))
    Rz = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])  # in the body's own frame
    to_pinch = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # body (x, y, z) -> pinch (y, z, x)
    held = to_pinch @ Rz
    return ObjectGeometry(verts, _convex_triangles(verts), mass, np.array([ixx, iyy, izz]), s, held)


def object_geometry(shape: str, size_m: float, density_kg_m3: float) -> ObjectGeometry:
    """Geometry by shape name: 'cube' or 'prism'."""
    makers = {"cube": cube_geometry, "prism": prism_geometry}
    if shape not in makers:
        raise ValueError(f"object shape {shape!r} is not one of {', '.join(makers)}")
    return makers[shape](size_m, density_kg_m3)


def create_body(client, geometry: ObjectGeometry, lateral_friction: float, restitution: float,
                rolling_friction: float, spinning_friction: float) -> int:
    """Add the object to a PyBullet world as a convex rigid body without a visual shape; returns its body id.

    Its picture comes from `sim.rendering.CompositingRenderer`, which draws it over the scene.
    """
    from sim.bullet import pb

    col = client.createCollisionShape(pb.GEOM_MESH, vertices=geometry.vertices_m.tolist())
    body = client.createMultiBody(baseMass=geometry.mass_kg, baseCollisionShapeIndex=col, baseVisualShapeIndex=-1,
                                  basePosition=[0, 0, 1.0])
    client.changeDynamics(body, -1, localInertiaDiagonal=geometry.inertia_diag_kg_m2.tolist(),
                          lateralFriction=lateral_friction, restitution=restitution,
                          rollingFriction=rolling_friction, spinningFriction=spinning_friction,
                          linearDamping=0.0, angularDamping=0.0)
    return body
