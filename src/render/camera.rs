//! A pinhole camera in the world frame (m, z up) and the two ways `render` moves it.

/// How the camera moves with the robot.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CameraMode {
    /// A fixed offset behind (−x) and beside (−y) the CoM, moving with it.
    Follow,
    /// Circles the CoM once every [`ORBIT_PERIOD_S`].
    Orbit,
}

impl std::str::FromStr for CameraMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "follow" => Ok(Self::Follow),
            "orbit" => Ok(Self::Orbit),
            other => Err(format!("--camera = {other}: known cameras: follow, orbit")),
        }
    }
}

/// Seconds per turn of the orbit camera: slow enough that the gait stays readable.
pub const ORBIT_PERIOD_S: f64 = 30.0;
/// Where the follow camera sits relative to the point it looks at (m): behind, beside, above.
const FOLLOW_OFFSET: [f64; 3] = [-1.4, -2.5, 0.9];
/// Height of the point looked at (m): about the robot's centre, fixed so that the picture does not
/// bob with every tip-over.
const TARGET_HEIGHT_M: f64 = 0.35;
/// Vertical field of view (rad).
const FOV_Y: f64 = 50.0 * std::f64::consts::PI / 180.0;
/// Points closer than this along the view axis (m) are clipped: the projection blows up at 0.
pub const NEAR_M: f64 = 0.05;
/// Where clipping puts cut ends (m): just in front of the near plane, so that rounding cannot push
/// them behind it and lose them in [`Camera::project`].
const CUT_M: f64 = NEAR_M * 1.01;

/// A pinhole camera: eye position and orthonormal basis (m, world), focal length and principal
/// point (px).
#[derive(Clone, Copy, Debug)]
pub struct Camera {
    pub eye: [f64; 3],
    right: [f64; 3],
    up: [f64; 3],
    forward: [f64; 3],
    focal_px: f64,
    centre_px: [f64; 2],
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn normalise(a: [f64; 3]) -> [f64; 3] {
    let n = dot(a, a).sqrt();
    [a[0] / n, a[1] / n, a[2] / n]
}

impl Camera {
    /// A camera at `eye` looking at `target` (m), z up, for a `width` × `height` px image.
    /// `eye` must not be straight above or below `target`.
    pub fn look_at(eye: [f64; 3], target: [f64; 3], width: u32, height: u32) -> Self {
        let forward = normalise(sub(target, eye));
        let right = normalise(cross(forward, [0.0, 0.0, 1.0]));
        let up = cross(right, forward);
        Self {
            eye,
            right,
            up,
            forward,
            focal_px: f64::from(height) / 2.0 / (FOV_Y / 2.0).tan(),
            centre_px: [f64::from(width) / 2.0, f64::from(height) / 2.0],
        }
    }

    /// The camera of `mode` at time `t_s` (s) for a robot whose CoM is at `com` (m).
    pub fn for_mode(mode: CameraMode, com: [f64; 3], t_s: f64, width: u32, height: u32) -> Self {
        let target = [com[0], com[1], TARGET_HEIGHT_M];
        let offset = match mode {
            CameraMode::Follow => FOLLOW_OFFSET,
            CameraMode::Orbit => {
                // Start where the follow camera is, then turn counter-clockwise seen from above.
                let [ox, oy, oz] = FOLLOW_OFFSET;
                let r = ox.hypot(oy);
                let a = oy.atan2(ox) + std::f64::consts::TAU * t_s / ORBIT_PERIOD_S;
                [r * a.cos(), r * a.sin(), oz]
            }
        };
        let eye = [
            target[0] + offset[0],
            target[1] + offset[1],
            target[2] + offset[2],
        ];
        Self::look_at(eye, target, width, height)
    }

    /// Depth of `p` along the view axis (m); larger is farther.
    pub fn depth(&self, p: [f64; 3]) -> f64 {
        dot(sub(p, self.eye), self.forward)
    }

    /// Pixel coordinates (x right, y down) and depth (m) of `p`, or `None` when it is closer than
    /// [`NEAR_M`] (behind the camera included).
    pub fn project(&self, p: [f64; 3]) -> Option<([f64; 2], f64)> {
        let d = sub(p, self.eye);
        let z = dot(d, self.forward);
        (z >= NEAR_M).then(|| (self.pixel(dot(d, self.right), dot(d, self.up), z), z))
    }

    fn pixel(&self, x: f64, y: f64, z: f64) -> [f64; 2] {
        [
            self.centre_px[0] + self.focal_px * x / z,
            self.centre_px[1] - self.focal_px * y / z,
        ]
    }

    /// The segment a–b in pixels, cut at the near plane; `None` when all of it is behind.
    pub fn project_segment(&self, a: [f64; 3], b: [f64; 3]) -> Option<[[f64; 2]; 2]> {
        let (za, zb) = (self.depth(a), self.depth(b));
        if za < NEAR_M && zb < NEAR_M {
            return None;
        }
        // Move the end behind the near plane along the segment onto it.
        let cut = |p: [f64; 3], zp: f64, q: [f64; 3], zq: f64| {
            if zp >= NEAR_M {
                return p;
            }
            let s = (CUT_M - zp) / (zq - zp);
            [
                p[0] + s * (q[0] - p[0]),
                p[1] + s * (q[1] - p[1]),
                p[2] + s * (q[2] - p[2]),
            ]
        };
        let (a, b) = (cut(a, za, b, zb), cut(b, zb, a, za));
        Some([self.project(a)?.0, self.project(b)?.0])
    }

    /// The part of the convex polygon `pts` (m, world) in front of the near plane
    /// (Sutherland–Hodgman against that one plane): the ground patch reaches behind the camera.
    pub fn clip_polygon(&self, pts: &[[f64; 3]]) -> Vec<[f64; 3]> {
        let mut out = Vec::with_capacity(pts.len() + 1);
        for (i, &p) in pts.iter().enumerate() {
            let q = pts[(i + 1) % pts.len()];
            let (zp, zq) = (self.depth(p), self.depth(q));
            if zp >= NEAR_M {
                out.push(p);
            }
            if (zp >= NEAR_M) != (zq >= NEAR_M) {
                let s = (CUT_M - zp) / (zq - zp);
                out.push([
                    p[0] + s * (q[0] - p[0]),
                    p[1] + s * (q[1] - p[1]),
                    p[2] + s * (q[2] - p[2]),
                ]);
            }
        }
        out
    }

    /// Pixels per metre at depth `z` (m): how thick a rod of given radius looks there.
    pub fn px_per_m(&self, z: f64) -> f64 {
        self.focal_px / z.max(NEAR_M)
    }
}

/// The segment p–q (px) inside the rectangle `[lo, hi]` (Liang–Barsky), or `None` when it misses.
/// Near-plane points project thousands of pixels away; clipping here keeps directions exact.
pub fn clip_segment_2d(
    p: [f64; 2],
    q: [f64; 2],
    lo: [f64; 2],
    hi: [f64; 2],
) -> Option<[[f64; 2]; 2]> {
    let d = [q[0] - p[0], q[1] - p[1]];
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for k in 0..2 {
        for (num, den) in [(p[k] - lo[k], -d[k]), (hi[k] - p[k], d[k])] {
            // Inside this edge where den · t ≤ num.
            if den == 0.0 {
                if num < 0.0 {
                    return None;
                }
            } else if den < 0.0 {
                t0 = t0.max(num / den);
            } else {
                t1 = t1.min(num / den);
            }
        }
    }
    (t0 <= t1).then(|| {
        let at = |t: f64| [p[0] + t * d[0], p[1] + t * d[1]];
        [at(t0), at(t1)]
    })
}

/// The polygon `pts` (px) cut to the rectangle `[lo, hi]` (Sutherland–Hodgman, four edges).
pub fn clip_polygon_2d(pts: &[[f64; 2]], lo: [f64; 2], hi: [f64; 2]) -> Vec<[f64; 2]> {
    let mut poly = pts.to_vec();
    for (k, bound, keep_below) in [
        (0, lo[0], false),
        (0, hi[0], true),
        (1, lo[1], false),
        (1, hi[1], true),
    ] {
        let inside = |p: &[f64; 2]| {
            if keep_below {
                p[k] <= bound
            } else {
                p[k] >= bound
            }
        };
        let mut out = Vec::with_capacity(poly.len() + 2);
        for (i, p) in poly.iter().enumerate() {
            let q = &poly[(i + 1) % poly.len()];
            if inside(p) {
                out.push(*p);
            }
            if inside(p) != inside(q) {
                let s = (bound - p[k]) / (q[k] - p[k]);
                out.push([p[0] + s * (q[0] - p[0]), p[1] + s * (q[1] - p[1])]);
            }
        }
        poly = out;
        if poly.is_empty() {
            break;
        }
    }
    poly
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_point_looked_at_lands_on_the_image_centre() {
        let cam = Camera::look_at([-2.0, -3.0, 1.5], [1.0, 0.5, 0.3], 640, 480);
        let (px, z) = cam.project([1.0, 0.5, 0.3]).unwrap();
        assert!(
            (px[0] - 320.0).abs() < 1e-9 && (px[1] - 240.0).abs() < 1e-9,
            "{px:?}"
        );
        let expected = (3.0f64.powi(2) + 3.5f64.powi(2) + 1.2f64.powi(2)).sqrt();
        assert!((z - expected).abs() < 1e-9);
    }

    #[test]
    fn up_is_up_and_right_is_right() {
        // Looking along +x from the origin: +z is above the centre, −y is to the right.
        let cam = Camera::look_at([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], 200, 100);
        let above = cam.project([2.0, 0.0, 0.5]).unwrap().0;
        let right = cam.project([2.0, -0.5, 0.0]).unwrap().0;
        assert!(above[1] < 50.0 && (above[0] - 100.0).abs() < 1e-9);
        assert!(right[0] > 100.0 && (right[1] - 50.0).abs() < 1e-9);
        // A 50° vertical field of view: a point at half the view angle lands on the top edge.
        let edge = cam
            .project([1.0, 0.0, (25f64).to_radians().tan()])
            .unwrap()
            .0;
        assert!(edge[1].abs() < 1e-9, "{edge:?}");
    }

    #[test]
    fn depth_orders_points_by_distance_along_the_view() {
        let cam = Camera::for_mode(CameraMode::Follow, [0.0, 0.0, 0.3], 0.0, 320, 240);
        let near = cam.project([-0.5, -0.5, 0.3]).unwrap().1;
        let mid = cam.project([0.0, 0.0, 0.3]).unwrap().1;
        let far = cam.project([0.5, 0.5, 0.3]).unwrap().1;
        assert!(near < mid && mid < far, "{near} {mid} {far}");
    }

    #[test]
    fn points_behind_the_camera_are_not_projected_and_segments_are_cut() {
        let cam = Camera::look_at([0.0, 0.0, 1.0], [1.0, 0.0, 1.0], 100, 100);
        assert!(cam.project([-1.0, 0.0, 1.0]).is_none());
        assert!(
            cam.project_segment([-1.0, 0.0, 0.0], [-2.0, 0.0, 0.0])
                .is_none()
        );
        let [a, b] = cam
            .project_segment([-1.0, 0.0, 0.0], [2.0, 0.0, 0.0])
            .unwrap();
        assert!(a.iter().chain(&b).all(|v| v.is_finite()));
        // The far end projects where it would on its own.
        assert_eq!(b, cam.project([2.0, 0.0, 0.0]).unwrap().0);
    }

    #[test]
    fn a_polygon_reaching_behind_the_camera_is_cut_at_the_near_plane() {
        let cam = Camera::look_at([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], 100, 100);
        let square = [
            [-5.0, -5.0, 0.0],
            [5.0, -5.0, 0.0],
            [5.0, 5.0, 0.0],
            [-5.0, 5.0, 0.0],
        ];
        let cut = cam.clip_polygon(&square);
        assert!(cut.len() >= 3);
        assert!(cut.iter().all(|&p| cam.depth(p) >= NEAR_M - 1e-12));
        assert_eq!(
            cam.clip_polygon(&square.map(|p| [p[0] - 20.0, p[1], p[2]]))
                .len(),
            0
        );
    }

    #[test]
    fn clipping_in_pixels_keeps_directions() {
        let (lo, hi) = ([0.0, 0.0], [100.0, 100.0]);
        let [a, b] = clip_segment_2d([-1.0e5, 50.0], [50.0, 50.0], lo, hi).unwrap();
        assert_eq!((a, b), ([0.0, 50.0], [50.0, 50.0]));
        // A diagonal from far outside stays on its line.
        let [a, _] = clip_segment_2d([-1.0e5, -1.0e5], [50.0, 50.0], lo, hi).unwrap();
        assert!((a[0] - a[1]).abs() < 1e-9 && a[0].abs() < 1e-6);
        assert!(clip_segment_2d([-10.0, -10.0], [-5.0, 200.0], lo, hi).is_none());
        let big = [[-1e5, -1e5], [1e5, -1e5], [1e5, 1e5], [-1e5, 1e5]];
        let cut = clip_polygon_2d(&big, lo, hi);
        assert_eq!(cut.len(), 4);
        assert!(
            cut.iter()
                .all(|p| (0.0..=100.0).contains(&p[0]) && (0.0..=100.0).contains(&p[1]))
        );
    }

    #[test]
    fn the_orbit_starts_at_the_follow_view_and_turns() {
        let com = [3.0, 1.0, 0.4];
        let f = Camera::for_mode(CameraMode::Follow, com, 0.0, 100, 100);
        let o0 = Camera::for_mode(CameraMode::Orbit, com, 0.0, 100, 100);
        let o1 = Camera::for_mode(CameraMode::Orbit, com, ORBIT_PERIOD_S / 4.0, 100, 100);
        assert!(f.eye.iter().zip(&o0.eye).all(|(a, b)| (a - b).abs() < 1e-9));
        assert!((o1.eye[0] - o0.eye[0]).abs() > 1.0);
        // Both keep the CoM's column in the middle of the picture.
        for c in [f, o1] {
            let px = c.project([com[0], com[1], TARGET_HEIGHT_M]).unwrap().0;
            assert!((px[0] - 50.0).abs() < 1e-6);
        }
    }
}
