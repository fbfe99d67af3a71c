//! Drawing one frame into an RGB buffer: ground, blocks, CoM trail, robot, text.
//!
//! Order: the ground plane and its grid first, then the blocks far to near, then the trail, then the
//! robot's rods, cables and nodes far to near (painter's order by mean depth), then the overlay.
//! The robot always stands above the ground, so only its own parts need sorting against each other.
//! Every colour drawn is one of [`palette`], so the GIF needs no per-frame quantisation.

use super::camera::{Camera, clip_polygon_2d, clip_segment_2d};
use super::ground::GroundBox;
use anyhow::{Result, anyhow};
use plotters::prelude::*;
use tt4_shared::geometry::{CABLES_NODES, RODS_NODES};
use tt4_shared::state::{CABLES, NODES};

/// Tension at the top of the colour map (N); higher tensions get its last colour.
pub const TENSION_MAX_N: f64 = 60.0;
/// Levels of the tension colour map.
const TENSION_LEVELS: usize = 24;
/// Grid spacing on the ground (m).
const GRID_M: f64 = 0.5;
/// Half side of the square of ground drawn around the point looked at (m).
const GROUND_HALF_M: f64 = 7.0;
/// Blocks farther than this from the point looked at are not drawn (m): they are small or hidden,
/// and rough ground has thousands.
const BLOCK_RADIUS_M: f64 = 5.0;
/// Height of the trail above the ground (m), so that it is not lost in the grid.
const TRAIL_Z_M: f64 = 0.003;
/// Levels of block-top shading by height.
const BLOCK_SHADES: usize = 8;

const SKY: [u8; 3] = [226, 234, 242];
const GROUND: [u8; 3] = [214, 218, 206];
const GRID: [u8; 3] = [188, 192, 180];
const AXIS: [u8; 3] = [150, 154, 144];
const ROD: [u8; 3] = [110, 66, 30];
const NODE: [u8; 3] = [40, 40, 40];
const TRAIL: [u8; 3] = [186, 40, 160];
/// Greys from black to white: text is drawn black on white panels and its anti-aliased edges blend
/// into these.
const GREYS: usize = 32;

fn rgb(c: [u8; 3]) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

/// The colour of a cable at `tension_n` (N): blue when slack, through yellow, to red at
/// [`TENSION_MAX_N`] and above; quantised to [`TENSION_LEVELS`] palette colours.
pub fn tension_colour(tension_n: f64) -> [u8; 3] {
    let s = (tension_n / TENSION_MAX_N).clamp(0.0, 1.0);
    let level = (s * (TENSION_LEVELS - 1) as f64).round() as usize;
    tension_level_colour(level)
}

fn tension_level_colour(level: usize) -> [u8; 3] {
    let s = level as f64 / (TENSION_LEVELS - 1) as f64;
    let stops = [
        (0.0, [50, 90, 210]),
        (0.5, [235, 200, 40]),
        (1.0, [205, 30, 30]),
    ];
    let i = usize::from(s > 0.5);
    let (s0, c0) = stops[i];
    let (s1, c1) = stops[i + 1];
    let f = (s - s0) / (s1 - s0);
    std::array::from_fn(|k| (f64::from(c0[k]) + f * (f64::from(c1[k]) - f64::from(c0[k]))) as u8)
}

fn block_top(shade: usize) -> [u8; 3] {
    // Higher blocks are darker, so steps read as steps.
    let f = shade as f64 / (BLOCK_SHADES - 1) as f64;
    [
        (205.0 - 60.0 * f) as u8,
        (195.0 - 70.0 * f) as u8,
        (170.0 - 75.0 * f) as u8,
    ]
}

fn darker(c: [u8; 3], f: f64) -> [u8; 3] {
    c.map(|v| (f64::from(v) * f) as u8)
}

/// Side faces facing ±x and ±y are shaded differently, as if lit from one side.
const SIDE_X: f64 = 0.82;
const SIDE_Y: f64 = 0.68;

/// Every colour a frame is drawn with: the GIF's global palette.
pub fn palette() -> Vec<[u8; 3]> {
    let mut p: Vec<[u8; 3]> = (0..GREYS)
        .map(|i| [(i * 255 / (GREYS - 1)) as u8; 3])
        .collect();
    p.extend([SKY, GROUND, GRID, AXIS, ROD, NODE, TRAIL]);
    p.extend((0..TENSION_LEVELS).map(tension_level_colour));
    for s in 0..BLOCK_SHADES {
        let top = block_top(s);
        p.extend([top, darker(top, SIDE_X), darker(top, SIDE_Y)]);
    }
    p
}

/// What one frame shows.
pub struct View<'a> {
    pub camera: &'a Camera,
    /// Node positions (m, world).
    pub nodes: &'a [[f64; 3]; NODES],
    /// Cable tensions (N).
    pub tensions: &'a [f64; CABLES],
    /// Rod radius (m).
    pub rod_radius_m: f64,
    /// The point the camera looks at (m): ground and blocks are drawn around it.
    pub focus: [f64; 3],
    /// CoM positions so far (m, world), oldest first.
    pub trail: &'a [[f64; 3]],
    pub ground: &'a [GroundBox],
    /// Lines of the overlay, top left.
    pub text: &'a [String],
}

type Px = (i32, i32);

fn px(p: [f64; 2]) -> Px {
    (p[0].round() as i32, p[1].round() as i32)
}

/// Drawing happens inside the picture grown by this margin (px): wide enough for the thickest
/// line's caps, small enough that no coordinate goes wild.
const MARGIN_PX: f64 = 32.0;

/// Clip rectangle of a `width` × `height` picture.
fn bounds(width: u32, height: u32) -> ([f64; 2], [f64; 2]) {
    (
        [-MARGIN_PX, -MARGIN_PX],
        [f64::from(width) + MARGIN_PX, f64::from(height) + MARGIN_PX],
    )
}

/// The world segment a–b as pixels inside the picture, if any of it is visible.
fn segment(cam: &Camera, a: [f64; 3], b: [f64; 3], size: (u32, u32)) -> Option<(Px, Px)> {
    let [p, q] = cam.project_segment(a, b)?;
    let (lo, hi) = bounds(size.0, size.1);
    let [p, q] = clip_segment_2d(p, q, lo, hi)?;
    Some((px(p), px(q)))
}

/// The world polygon `pts` (convex) as pixels inside the picture; empty when it is not visible.
fn polygon(cam: &Camera, pts: &[[f64; 3]], size: (u32, u32)) -> Vec<Px> {
    let projected: Vec<[f64; 2]> = cam
        .clip_polygon(pts)
        .iter()
        .filter_map(|&p| cam.project(p).map(|(q, _)| q))
        .collect();
    let (lo, hi) = bounds(size.0, size.1);
    clip_polygon_2d(&projected, lo, hi)
        .into_iter()
        .map(px)
        .collect()
}

/// One robot part in painter's order.
enum Part {
    Line(Px, Px, [u8; 3], u32),
    Dot(Px, [u8; 3], i32),
}

/// Draws `view` into `buf` (packed RGB, `width` × `height`).
pub fn draw(buf: &mut [u8], width: u32, height: u32, view: &View<'_>) -> Result<()> {
    let err = |e: DrawingAreaErrorKind<_>| anyhow!("drawing a frame: {e}");
    let root = BitMapBackend::with_buffer(buf, (width, height)).into_drawing_area();
    root.fill(&rgb(SKY)).map_err(err)?;
    let cam = view.camera;
    let [fx, fy, _] = view.focus;
    // The ground patch, cut at the near plane, then its grid snapped to the world so that it moves
    // past with the robot rather than with the camera.
    let (gx, gy) = (
        (fx / GRID_M).round() * GRID_M,
        (fy / GRID_M).round() * GRID_M,
    );
    let h = GROUND_HALF_M;
    let patch = [
        [gx - h, gy - h, 0.0],
        [gx + h, gy - h, 0.0],
        [gx + h, gy + h, 0.0],
        [gx - h, gy + h, 0.0],
    ];
    let size = (width, height);
    let poly = polygon(cam, &patch, size);
    if poly.len() >= 3 {
        root.draw(&Polygon::new(poly, rgb(GROUND).filled()))
            .map_err(err)?;
    }
    let lines = (2.0 * h / GRID_M).round() as i32;
    for i in 0..=lines {
        let o = -h + f64::from(i) * GRID_M;
        for (a, b, on_axis) in [
            (
                [gx + o, gy - h, 0.0],
                [gx + o, gy + h, 0.0],
                (gx + o).abs() < 1e-6,
            ),
            (
                [gx - h, gy + o, 0.0],
                [gx + h, gy + o, 0.0],
                (gy + o).abs() < 1e-6,
            ),
        ] {
            if let Some((p, q)) = segment(cam, a, b, size) {
                let c = if on_axis { AXIS } else { GRID };
                root.draw(&PathElement::new(vec![p, q], rgb(c)))
                    .map_err(err)?;
            }
        }
    }
    draw_blocks(&root, view, size).map_err(err)?;
    for w in view.trail.windows(2) {
        let lift = |p: [f64; 3]| [p[0], p[1], TRAIL_Z_M];
        if let Some((p, q)) = segment(cam, lift(w[0]), lift(w[1]), size) {
            root.draw(&PathElement::new(vec![p, q], rgb(TRAIL).stroke_width(2)))
                .map_err(err)?;
        }
    }
    draw_robot(&root, view, size).map_err(err)?;
    draw_overlay(&root, size, view.text).map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;
type DrawResult<'a> =
    std::result::Result<(), DrawingAreaErrorKind<<BitMapBackend<'a> as DrawingBackend>::ErrorType>>;

fn draw_blocks<'a>(root: &Area<'a>, view: &View<'_>, size: (u32, u32)) -> DrawResult<'a> {
    let cam = view.camera;
    let [fx, fy, _] = view.focus;
    let top_z = view.ground.iter().map(|b| b.max[2]).fold(1e-9, f64::max);
    let mut faces: Vec<(f64, Vec<Px>, [u8; 3])> = Vec::new();
    for b in view.ground {
        let c = [
            (b.min[0] + b.max[0]) / 2.0,
            (b.min[1] + b.max[1]) / 2.0,
            (b.min[2] + b.max[2]) / 2.0,
        ];
        if (c[0] - fx).hypot(c[1] - fy) > BLOCK_RADIUS_M || cam.depth(c) < 0.0 {
            continue;
        }
        let shade = ((b.max[2] / top_z) * (BLOCK_SHADES - 1) as f64).round() as usize;
        let top = block_top(shade.min(BLOCK_SHADES - 1));
        let (lo, hi) = (b.min, b.max);
        // The face where coordinate `axis` is at its min (side 0) or max (side 1): its corners
        // run (0, 0), (1, 0), (1, 1), (0, 1) over the other two axes in index order.
        let face = |axis: usize, side: usize| {
            let (p, q) = match axis {
                0 => (1, 2),
                1 => (0, 2),
                _ => (0, 1),
            };
            [(0, 0), (1, 0), (1, 1), (0, 1)].map(|(i, j)| {
                let mut k = [side; 3];
                (k[p], k[q]) = (i, j);
                [
                    [lo[0], hi[0]][k[0]],
                    [lo[1], hi[1]][k[1]],
                    [lo[2], hi[2]][k[2]],
                ]
            })
        };
        // Each face: corners and whether the eye is on its outer side.
        let e = cam.eye;
        let candidates = [
            (face(2, 1), e[2] > hi[2], top),
            (face(1, 0), e[1] < lo[1], darker(top, SIDE_Y)),
            (face(1, 1), e[1] > hi[1], darker(top, SIDE_Y)),
            (face(0, 0), e[0] < lo[0], darker(top, SIDE_X)),
            (face(0, 1), e[0] > hi[0], darker(top, SIDE_X)),
        ];
        for (corners, visible, colour) in candidates {
            if !visible {
                continue;
            }
            let pts = polygon(cam, &corners, size);
            if pts.len() >= 3 {
                faces.push((cam.depth(c), pts, colour));
            }
        }
    }
    faces.sort_by(|a, b| b.0.total_cmp(&a.0));
    for (_, pts, colour) in faces {
        let outline = darker(colour, SIDE_Y);
        let mut closed = pts.clone();
        closed.push(pts[0]);
        root.draw(&Polygon::new(pts, rgb(colour).filled()))?;
        root.draw(&PathElement::new(closed, rgb(nearest_shade(outline))))?;
    }
    Ok(())
}

/// Block outlines use the next darker palette shade rather than a colour off the palette.
fn nearest_shade(c: [u8; 3]) -> [u8; 3] {
    let s = (0..BLOCK_SHADES)
        .flat_map(|s| {
            let t = block_top(s);
            [t, darker(t, SIDE_X), darker(t, SIDE_Y)]
        })
        .min_by_key(|t| {
            (0..3)
                .map(|k| (i32::from(t[k]) - i32::from(c[k])).pow(2))
                .sum::<i32>()
        });
    s.unwrap_or(c)
}

fn draw_robot<'a>(root: &Area<'a>, view: &View<'_>, size: (u32, u32)) -> DrawResult<'a> {
    let cam = view.camera;
    let mut parts: Vec<(f64, Part)> = Vec::with_capacity(RODS_NODES.len() + CABLES + NODES);
    let mid_depth = |a: [f64; 3], b: [f64; 3]| (cam.depth(a) + cam.depth(b)) / 2.0;
    for (c, &(a, b)) in CABLES_NODES.iter().enumerate() {
        let (pa, pb) = (view.nodes[a], view.nodes[b]);
        if let Some((p, q)) = segment(cam, pa, pb, size) {
            let colour = tension_colour(view.tensions[c]);
            parts.push((mid_depth(pa, pb), Part::Line(p, q, colour, 2)));
        }
    }
    for &(a, b) in &RODS_NODES {
        let (pa, pb) = (view.nodes[a], view.nodes[b]);
        if let Some((p, q)) = segment(cam, pa, pb, size) {
            let d = mid_depth(pa, pb);
            // Drawn thicker than life (×1.6) so that rods read as rods at GIF sizes.
            let w = (3.2 * view.rod_radius_m * cam.px_per_m(d)).clamp(3.0, 16.0);
            parts.push((d, Part::Line(p, q, ROD, w.round() as u32)));
        }
    }
    for n in view.nodes {
        if let Some((p, d)) = cam.project(*n) {
            let r = (2.4 * view.rod_radius_m * cam.px_per_m(d)).clamp(2.0, 10.0);
            // Slightly in front of the rod it ends, so the node caps it.
            parts.push((d - 1e-3, Part::Dot(px(p), NODE, r.round() as i32)));
        }
    }
    parts.sort_by(|a, b| b.0.total_cmp(&a.0));
    for (_, part) in parts {
        match part {
            Part::Line(p, q, c, w) => {
                root.draw(&PathElement::new(vec![p, q], rgb(c).stroke_width(w)))?
            }
            Part::Dot(p, c, r) => root.draw(&Circle::new(p, r, rgb(c).filled()))?,
        }
    }
    Ok(())
}

fn draw_overlay<'a>(
    root: &Area<'a>,
    (width, height): (u32, u32),
    text: &[String],
) -> DrawResult<'a> {
    let font = ("sans-serif", 14).into_font().color(&BLACK);
    let line_h = 17;
    let w = 8 + 7 * text.iter().map(|t| t.chars().count()).max().unwrap_or(0) as i32;
    root.draw(&Rectangle::new(
        [(4, 4), (4 + w, 8 + line_h * text.len() as i32)],
        WHITE.filled(),
    ))?;
    for (i, t) in text.iter().enumerate() {
        root.draw(&Text::new(
            t.as_str(),
            (9, 7 + line_h * i as i32),
            font.clone(),
        ))?;
    }
    // Legend, bottom right (clear of the text however narrow the picture): the colour map with its
    // end values.
    let (bar_w, x1, y0) = (120, width as i32 - 12, height as i32 - 52);
    let x0 = x1 - bar_w;
    root.draw(&Rectangle::new(
        [(x0 - 8, y0), (x1 + 8, y0 + 48)],
        WHITE.filled(),
    ))?;
    root.draw(&Text::new("cable tension", (x0, y0 + 3), font.clone()))?;
    for i in 0..bar_w {
        let c = tension_colour(TENSION_MAX_N * f64::from(i) / f64::from(bar_w - 1));
        root.draw(&PathElement::new(
            vec![(x0 + i, y0 + 21), (x0 + i, y0 + 30)],
            rgb(c),
        ))?;
    }
    root.draw(&Text::new("0", (x0, y0 + 31), font.clone()))?;
    root.draw(&Text::new(
        format!("{TENSION_MAX_N:.0} N"),
        (x1 - 30, y0 + 31),
        font,
    ))?;
    Ok(())
}

/// Black text at pixel positions (top left of each line) on a packed RGB buffer: the film strip's
/// time labels.
pub fn draw_labels(buf: &mut [u8], width: u32, height: u32, labels: &[(String, Px)]) -> Result<()> {
    let err = |e: DrawingAreaErrorKind<_>| anyhow!("drawing labels: {e}");
    let root = BitMapBackend::with_buffer(buf, (width, height)).into_drawing_area();
    let font = ("sans-serif", 14).into_font().color(&BLACK);
    for (t, at) in labels {
        root.draw(&Text::new(t.as_str(), *at, font.clone()))
            .map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tension_colours_run_from_blue_to_red_and_saturate() {
        assert_eq!(tension_colour(0.0), tension_colour(-5.0));
        assert_eq!(tension_colour(TENSION_MAX_N), tension_colour(1e3));
        let (slack, taut) = (tension_colour(0.0), tension_colour(TENSION_MAX_N));
        assert!(slack[2] > slack[0] && taut[0] > taut[2]);
        let p = palette();
        assert!(p.len() <= 255, "{}", p.len());
        for t in [0.0, 7.3, 17.5, 42.0, 60.0] {
            assert!(p.contains(&tension_colour(t)));
        }
    }
}
