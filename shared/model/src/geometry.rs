//! Topology and build geometry of the six-bar spherical tensegrity (canonical NTRT `sixBarModel`
//! numbering; docs/model.md).
//!
//! 12 nodes, 6 rods in three mutually orthogonal parallel pairs, 24 cables (4 per node). The
//! icosahedron's 30 edges are the 24 cables plus 6 "gap" edges between the ends of parallel rods. Its
//! 20 faces are 8 closed (three cables) and 12 open (two cables and a gap). Closed faces connect
//! through open faces like the vertices of a cube; rolling in one direction visits the 6 closed faces
//! of one belt around a 3-fold axis.

use crate::state::{CABLES, NODES, RODS};

/// Rods as (node a, node b). The rod's local +z axis points from b to a.
pub const RODS_NODES: [(usize, usize); RODS] = [(0, 1), (3, 2), (4, 5), (7, 6), (8, 11), (9, 10)];

/// Cables as (node, node), in motor order.
pub const CABLES_NODES: [(usize, usize); CABLES] = [
    (0, 4),
    (0, 5),
    (0, 8),
    (0, 9),
    (1, 6),
    (1, 7),
    (1, 8),
    (1, 9),
    (2, 6),
    (2, 7),
    (2, 10),
    (2, 11),
    (3, 4),
    (3, 5),
    (3, 10),
    (3, 11),
    (4, 8),
    (4, 11),
    (5, 9),
    (5, 10),
    (6, 9),
    (6, 10),
    (7, 8),
    (7, 11),
];

/// Number of faces of the icosahedron.
pub const FACES: usize = 20;

/// Faces as node triples (NTRT face ids).
pub const FACES_NODES: [[usize; 3]; FACES] = [
    [0, 4, 8],
    [0, 8, 9],
    [0, 5, 9],
    [0, 3, 5],
    [0, 3, 4],
    [3, 4, 11],
    [3, 10, 11],
    [3, 5, 10],
    [2, 7, 11],
    [2, 10, 11],
    [2, 6, 10],
    [1, 2, 6],
    [1, 2, 7],
    [1, 7, 8],
    [1, 8, 9],
    [1, 6, 9],
    [4, 7, 8],
    [5, 6, 9],
    [5, 6, 10],
    [4, 7, 11],
];

/// The 8 closed faces (all three edges are cables).
pub const CLOSED_FACES: [usize; 8] = [0, 2, 5, 7, 8, 10, 13, 15];

/// The default rolling belt (3-fold axis through closed faces 2 and 8), in rolling order. These are
/// the six conditions (base faces) of training.
pub const BELT: [usize; 6] = [0, 5, 7, 10, 15, 13];

/// The four belts: (axis face, antipodal axis face, 6-cycle of ground faces).
pub const BELTS: [(usize, usize, [usize; 6]); 4] = [
    (2, 8, [0, 5, 7, 10, 15, 13]),
    (5, 15, [0, 2, 7, 10, 8, 13]),
    (0, 10, [2, 7, 5, 8, 13, 15]),
    (7, 13, [0, 2, 15, 10, 8, 5]),
];

/// The face whose outward normal is the default belt's axis ([`BELTS`]`[0]`).
pub const BELT_AXIS_FACE: usize = 2;

/// The default belt's rolling direction (unit, horizontal, world frame) for node positions in the
/// world frame (z up): ẑ × n₂ projected on the ground, n₂ the outward normal of the axis face.
/// Rolling forward turns the robot the same way about that axis on every face of the belt, so
/// one sign serves them all; on every settled start it is +x (see the tests).
pub fn belt_heading(nodes: &[[f64; 3]; NODES]) -> [f64; 3] {
    let axis = face_normal(nodes, BELT_AXIS_FACE);
    // ẑ × a = (−a_y, a_x, 0): horizontal by construction.
    normalize([-axis[1], axis[0], 0.0])
}

/// Whether a face is closed.
pub fn is_closed(face: usize) -> bool {
    CLOSED_FACES.contains(&face)
}

/// The cable index joining two nodes, if any.
pub fn cable_between(a: usize, b: usize) -> Option<usize> {
    CABLES_NODES
        .iter()
        .position(|&(p, q)| (p, q) == (a, b) || (p, q) == (b, a))
}

/// The three edges of a face as node pairs.
pub fn face_edges(face: usize) -> [(usize, usize); 3] {
    let [a, b, c] = FACES_NODES[face];
    [(a, b), (b, c), (a, c)]
}

/// Faces sharing an edge with `face` (three of them).
pub fn face_neighbours(face: usize) -> [usize; 3] {
    let mut out = [usize::MAX; 3];
    for (k, (a, b)) in face_edges(face).into_iter().enumerate() {
        out[k] = (0..FACES)
            .find(|&g| g != face && FACES_NODES[g].contains(&a) && FACES_NODES[g].contains(&b))
            .expect("every icosahedron edge has two faces");
    }
    out
}

/// Closed faces reachable from closed face `face` by one roll, each with the open face between:
/// (open face, closed face). Three of them (the cube graph).
pub fn closed_neighbours(face: usize) -> [(usize, usize); 3] {
    let mut out = [(usize::MAX, usize::MAX); 3];
    for (k, open) in face_neighbours(face).into_iter().enumerate() {
        let next = face_neighbours(open)
            .into_iter()
            .find(|&g| g != face && is_closed(g))
            .expect("each open face bridges two closed faces");
        out[k] = (open, next);
    }
    out
}

/// The face after `face` in the default belt's rolling order, if `face` is on the belt.
pub fn belt_successor(face: usize) -> Option<usize> {
    BELT.iter()
        .position(|&f| f == face)
        .map(|i| BELT[(i + 1) % BELT.len()])
}

/// Node positions (m) of the Jessen equilibrium (parallel-rod spacing L/2), body frame centred on
/// the centre of mass.
pub fn jessen_nodes(rod_length_m: f64) -> [[f64; 3]; NODES] {
    let h = rod_length_m / 2.0;
    let a = rod_length_m / 4.0;
    [
        [-a, 0.0, h],
        [-a, 0.0, -h],
        [a, 0.0, -h],
        [a, 0.0, h],
        [0.0, -h, a],
        [0.0, h, a],
        [0.0, h, -a],
        [0.0, -h, -a],
        [-h, -a, 0.0],
        [-h, a, 0.0],
        [h, a, 0.0],
        [h, -a, 0.0],
    ]
}

/// Cable length (m) at the Jessen equilibrium: sqrt(6)/4 · L.
pub fn jessen_cable_length(rod_length_m: f64) -> f64 {
    6f64.sqrt() / 4.0 * rod_length_m
}

/// Unit normal of a face's plane, (b − a) × (c − a) normalised for its nodes [a, b, c]: smooth in
/// the node positions, unlike [`face_normal`]'s outward sign.
pub fn face_plane_normal(nodes: &[[f64; 3]; NODES], face: usize) -> [f64; 3] {
    let [a, b, c] = FACES_NODES[face].map(|i| nodes[i]);
    normalize(cross(sub(b, a), sub(c, a)))
}

/// Outward unit normal of a face given node positions (any frame); "outward" is away from the
/// centroid of all nodes.
pub fn face_normal(nodes: &[[f64; 3]; NODES], face: usize) -> [f64; 3] {
    let [a, b, c] = FACES_NODES[face].map(|i| nodes[i]);
    let mut n = face_plane_normal(nodes, face);
    let centre = centroid(nodes);
    let fc = [
        (a[0] + b[0] + c[0]) / 3.0 - centre[0],
        (a[1] + b[1] + c[1]) / 3.0 - centre[1],
        (a[2] + b[2] + c[2]) / 3.0 - centre[2],
    ];
    if dot(n, fc) < 0.0 {
        n = n.map(|v| -v);
    }
    n
}

/// The face whose outward normal points most along `down` (unit): the face the robot stands on.
pub fn ground_face(nodes: &[[f64; 3]; NODES], down: [f64; 3]) -> usize {
    let mut best = (f64::NEG_INFINITY, 0);
    for f in 0..FACES {
        let d = dot(face_normal(nodes, f), down);
        if d > best.0 {
            best = (d, f);
        }
    }
    best.1
}

/// Mean of the node positions.
pub fn centroid(nodes: &[[f64; 3]; NODES]) -> [f64; 3] {
    let mut c = [0.0; 3];
    for n in nodes {
        for d in 0..3 {
            c[d] += n[d] / NODES as f64;
        }
    }
    c
}

pub fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
/// The dot product of two 3-vectors.
pub fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
pub fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
pub fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}
pub fn normalize(a: [f64; 3]) -> [f64; 3] {
    let n = norm(a);
    a.map(|v| v / n)
}

/// The rod a node belongs to.
#[inline]
pub fn node_rod(node: usize) -> usize {
    // RODS_NODES: (0,1) (3,2) (4,5) (7,6) (8,11) (9,10)
    const MAP: [usize; NODES] = [0, 0, 1, 1, 2, 2, 3, 3, 4, 5, 5, 4];
    MAP[node]
}

/// Cable length (m) between surface anchors of radius `radius_m` at the Jessen build geometry of
/// rod length `rod_length_m` (all 24 cables are equivalent there). With `radius_m` = 0 it is the
/// node-to-node length √6/4 · L.
pub fn jessen_anchor_length(rod_length_m: f64, radius_m: f64) -> f64 {
    // Cable 0 runs from node 0 (rod 0, axis z) to node 4 (rod 2, axis y); each anchor moves by the
    // radius along the part of the cable direction perpendicular to its own rod.
    let nodes = jessen_nodes(rod_length_m);
    let (a, b) = CABLES_NODES[0];
    let end = |own: usize, other: usize| {
        let (p, q) = RODS_NODES[node_rod(own)];
        let axis = normalize(sub(nodes[p], nodes[q]));
        let d = sub(nodes[other], nodes[own]);
        let along = dot(d, axis);
        let perp = normalize([0, 1, 2].map(|k| d[k] - along * axis[k]));
        [0, 1, 2].map(|k| nodes[own][k] + radius_m * perp[k])
    };
    norm(sub(end(a, b), end(b, a)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_node_has_four_cables_and_one_rod() {
        for n in 0..NODES {
            let cables = CABLES_NODES
                .iter()
                .filter(|&&(a, b)| a == n || b == n)
                .count();
            let rods = RODS_NODES
                .iter()
                .filter(|&&(a, b)| a == n || b == n)
                .count();
            assert_eq!((cables, rods), (4, 1), "node {n}");
        }
    }

    #[test]
    fn jessen_cables_have_equal_length() {
        let nodes = jessen_nodes(1.033);
        for &(a, b) in &CABLES_NODES {
            let l = norm(sub(nodes[a], nodes[b]));
            assert!((l - jessen_cable_length(1.033)).abs() < 1e-12);
        }
    }

    #[test]
    fn closed_faces_are_exactly_those_with_three_cables() {
        for f in 0..FACES {
            let cables = face_edges(f)
                .iter()
                .filter(|&&(a, b)| cable_between(a, b).is_some())
                .count();
            assert_eq!(cables == 3, is_closed(f), "face {f}");
            assert!(cables >= 2, "face {f} has {cables} cables");
        }
    }

    #[test]
    fn closed_adjacency_matches_ntrt() {
        // NTRT `T6RollingController.cpp`, `node0AdjClose`: 0 -> 2 via 1, 5 via 4, 13 via 16.
        let mut n = closed_neighbours(0);
        n.sort();
        assert_eq!(n, [(1, 2), (4, 5), (16, 13)]);
        let mut n = closed_neighbours(10);
        n.sort();
        assert_eq!(n, [(9, 8), (11, 15), (18, 7)]);
    }

    #[test]
    fn belt_is_a_cycle_of_closed_neighbours() {
        for (axis, anti, cycle) in BELTS {
            for i in 0..6 {
                let (f, g) = (cycle[i], cycle[(i + 1) % 6]);
                assert!(
                    closed_neighbours(f).iter().any(|&(_, c)| c == g),
                    "{f}->{g}"
                );
                assert!(f != axis && f != anti);
            }
        }
    }

    #[test]
    fn closed_face_normals_are_octant_diagonals() {
        let nodes = jessen_nodes(1.0);
        let n0 = face_normal(&nodes, 0);
        let s = 1.0 / 3f64.sqrt();
        for (v, e) in n0.iter().zip([-s, -s, s]) {
            assert!((v - e).abs() < 1e-12);
        }
    }
}
