//! `tt4-cluster render` as a real process: the GIF and the film strip it writes decode back to the
//! frames and sizes asked for, and bad flags are refused by name.

use std::path::Path;
use std::process::{Command, Output};

const EXE: &str = env!("CARGO_BIN_EXE_tt4-cluster");

fn render(args: &[&str]) -> Output {
    Command::new(EXE)
        .arg("render")
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .expect("spawn tt4-cluster")
}

/// Number of frames, their size and delays (1/100 s) of a GIF file.
fn decode_gif(path: &Path) -> (usize, (u16, u16), Vec<u16>) {
    let file = std::fs::File::open(path).unwrap();
    let mut opts = gif::DecodeOptions::new();
    opts.set_color_output(gif::ColorOutput::Indexed);
    let mut d = opts.read_info(file).unwrap();
    let size = (d.width(), d.height());
    let mut delays = Vec::new();
    while let Some(f) = d.read_next_frame().unwrap() {
        assert_eq!((f.width, f.height), size, "every frame fills the picture");
        assert!(
            f.buffer.iter().any(|&i| i != f.buffer[0]),
            "a frame is not blank"
        );
        delays.push(f.delay);
    }
    (delays.len(), size, delays)
}

fn png_size(path: &Path) -> (u32, u32) {
    let d = png::Decoder::new(std::fs::File::open(path).unwrap());
    let r = d.read_info().unwrap();
    let info = r.info();
    (info.width, info.height)
}

/// The pictures a GIF viewer shows, RGB: each frame drawn over the one before, its transparent
/// pixels letting the one before show through.
fn composite_gif(path: &Path) -> Vec<Vec<u8>> {
    let mut opts = gif::DecodeOptions::new();
    opts.set_color_output(gif::ColorOutput::Indexed);
    let mut d = opts.read_info(std::fs::File::open(path).unwrap()).unwrap();
    let palette = d.global_palette().unwrap().to_vec();
    let mut canvas = vec![0u8; usize::from(d.width()) * usize::from(d.height()) * 3];
    let mut shown = Vec::new();
    while let Some(f) = d.read_next_frame().unwrap() {
        for (p, &i) in f.buffer.iter().enumerate() {
            if Some(i) != f.transparent {
                let c = usize::from(i) * 3;
                canvas[p * 3..p * 3 + 3].copy_from_slice(&palette[c..c + 3]);
            }
        }
        shown.push(canvas.clone());
    }
    shown
}

fn png_rgb(path: &Path) -> (Vec<u8>, usize) {
    let mut r = png::Decoder::new(std::fs::File::open(path).unwrap())
        .read_info()
        .unwrap();
    let mut buf = vec![0u8; r.output_buffer_size()];
    let info = r.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb);
    (buf, info.width as usize)
}

#[test]
fn render_writes_a_gif_of_seconds_times_fps_frames_and_a_film_strip() {
    let tmp = tempfile::tempdir().unwrap();
    let gif = tmp.path().join("tmp/x.gif");
    let out = render(&[
        "--controller",
        "hand",
        "--seconds",
        "3",
        "--width",
        "320",
        "--height",
        "240",
        "--out",
        gif.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // 3 s at the default fps, the control rate (10 Hz): one frame per control step.
    let (frames, size, delays) = decode_gif(&gif);
    assert_eq!(frames, 30);
    assert_eq!(size, (320, 240));
    assert!(delays.iter().all(|&d| d == 10), "{delays:?}");
    // 10 frames at half size in 5 columns, each under a 20-px label.
    assert_eq!(
        png_size(&gif.with_extension("png")),
        (5 * 160, 2 * (120 + 20))
    );
    // No temporary file is left beside them.
    let mut names: Vec<String> = std::fs::read_dir(gif.parent().unwrap())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["x.gif", "x.png"]);
}

#[test]
fn fps_subsamples_the_control_steps() {
    let tmp = tempfile::tempdir().unwrap();
    let gif = tmp.path().join("sub.gif");
    let out = render(&[
        "--controller",
        "lqr",
        "--camera",
        "orbit",
        "--terrain",
        "rough",
        "--seconds",
        "2",
        "--fps",
        "2.5",
        "--width",
        "200",
        "--height",
        "150",
        "--out",
        gif.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (frames, size, delays) = decode_gif(&gif);
    assert_eq!((frames, size), (5, (200, 150)));
    assert!(delays.iter().all(|&d| d == 40), "{delays:?}");
    // Small frames are not scaled down: 5 full-size cells in one row.
    let strip = gif.with_extension("png");
    assert_eq!(png_size(&strip), (5 * 200, 150 + 20));
    // What the GIF shows at each frame is what was drawn: the strip holds the drawn frames
    // themselves here, and only anti-aliased text edges may differ by the palette's rounding.
    let (cells, sw) = png_rgb(&strip);
    for (k, shown) in composite_gif(&gif).iter().enumerate() {
        let mut off = 0;
        for y in 0..150 {
            for x in 0..200 {
                let s = ((20 + y) * sw + k * 200 + x) * 3;
                let g = (y * 200 + x) * 3;
                if (0..3).any(|c| shown[g + c].abs_diff(cells[s + c]) > 40) {
                    off += 1;
                }
            }
        }
        assert!(off < 200 * 150 / 100, "frame {k}: {off} pixels differ");
    }
}

#[test]
fn bad_flags_are_refused_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    let gif = tmp.path().join("bad.gif");
    let g = gif.to_str().unwrap();
    let cases: [(&[&str], &str); 8] = [
        (&["--controller", "walk", "--out", g], "--controller = walk"),
        (
            &["--controller", "hand", "--base", "3", "--out", g],
            "--base = 3",
        ),
        (
            &["--controller", "hand", "--seconds", "0", "--out", g],
            "--seconds = 0",
        ),
        (
            &["--controller", "hand", "--seconds", "-2", "--out", g],
            "--seconds = -2",
        ),
        (
            &["--controller", "hand", "--width", "0", "--out", g],
            "--width = 0",
        ),
        (
            &["--controller", "hand", "--fps", "50", "--out", g],
            "--fps = 50",
        ),
        (
            &["--controller", "hand", "--camera", "drone", "--out", g],
            "--camera = drone",
        ),
        (&["--controller", "hand", "--out", "x.mp4"], "--out = x.mp4"),
    ];
    for (args, expected) in cases {
        let out = render(args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} must fail");
        assert!(stderr.contains(expected), "{args:?}: {stderr}");
    }
    assert!(!gif.exists());
}
