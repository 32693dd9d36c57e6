//! `report.html`: a capture result for a person to read, as one self-contained HTML file
//! that opens offline in any browser and can be mailed or archived beside `result.json`.
//!
//! Top to bottom: a header (model, frames, how many are trusted, cameras, the time each
//! stage took, the initialization's score, notes and sequence flags); per-frame plots of
//! the residual RMS per observation type, the points and silhouette rays used, the solver
//! iterations and each view's silhouette IoU, with flagged frames shaded; the joint
//! angles over time (degrees), one plot per limb; the shape coefficients against their
//! bounds, a coefficient on a bound marked; a table of the flagged frames with their
//! reasons; and overlay pictures (frame × camera) as thumbnails.
//!
//! Plots are SVG drawn by `plotters` without a font stack: its SVG backend writes each
//! label as a `<text>` element that the browser lays out, so the report needs neither
//! font files nor a rasteriser. Images are downscaled to [`THUMBNAIL_HEIGHT`] and embedded
//! as `data:` URIs; the page has inline CSS, no script and no external reference. Every
//! piece of text from the result (frame, camera and joint names, notes, flags) is
//! escaped.
//!
//! The page itself is written by hand: it has one fixed layout, and a template engine
//! would be a dependency for a dozen `write!` calls. Series keys are HTML beside each
//! plot rather than legends inside it, so they never cover the data.
//!
//! Units as in `result.json`: metres and degrees; residuals in field units (`F − L`) for
//! points and rays and metres for joints.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::ops::Range;
use std::path::{Path, PathBuf};

use base64::Engine as _;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::result::{ResultFile, ResultFrame};
use super::{IoError, write_atomic};
use crate::model::Model;
use crate::pose::{SHAPE_MAX, SHAPE_MIN};

/// Height of an embedded thumbnail, pixels (taller pictures are downscaled to it).
pub const THUMBNAIL_HEIGHT: u32 = 240;
/// A shape coefficient this close to one of its bounds is reported "on bound".
pub const ON_BOUND: f64 = 1e-3;

/// Size of a per-frame plot, pixels.
const PLOT_SIZE: (u32, u32) = (760, 250);
/// Shading of flagged frames on the per-frame plots.
const FLAGGED: RGBColor = RGBColor(250, 205, 205);
/// A value to look at: a coefficient on its bound.
const WARNING: RGBColor = RGBColor(214, 39, 40);
/// Series colours (Tableau 10), distinct for neighbours.
const SERIES: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
    RGBColor(214, 39, 40),
];

/// An overlay picture written beforehand, to show in the report's grid.
#[derive(Debug, Clone, PartialEq)]
pub struct Thumbnail {
    /// The frame's name, as in the result.
    pub frame: String,
    /// The camera's name, as in the result.
    pub camera: String,
    /// A PNG (or JPEG) file.
    pub png: PathBuf,
}

/// Writes the report of `result` (a capture with `model`) to `path` atomically, with
/// `thumbnails` embedded.
pub fn write_report(
    path: &Path,
    model: &Model,
    result: &ResultFile,
    thumbnails: &[Thumbnail],
) -> Result<(), IoError> {
    let html = report_html(model, result, thumbnails)?;
    write_atomic(path, |out| out.write_all(html.as_bytes()))
}

/// The report's HTML text. Fails only on a thumbnail that cannot be read (the error
/// names it); a plot that cannot be drawn is replaced by a line saying why.
pub fn report_html(
    model: &Model,
    result: &ResultFile,
    thumbnails: &[Thumbnail],
) -> Result<String, IoError> {
    let frames: Vec<String> = result.frames.iter().map(|f| f.name.clone()).collect();
    let flagged: Vec<bool> = result.frames.iter().map(|f| !f.flags.is_empty()).collect();
    let mut html = String::new();
    html.push_str(HEAD_START);
    let _ = write!(
        html,
        "<title>softcap report: {} ({} frames)</title>\n<style>{STYLE}</style>\n</head>\n<body>\n",
        escape(&result.model),
        frames.len()
    );
    header(&mut html, model, result);

    let per_frame = |id: &str, title: &str, y: &str, series: Vec<Series>, y_range: YRange| {
        figure(
            id,
            title,
            &series,
            frame_plot(id, title, y, &frames, &flagged, &series, y_range),
        )
    };

    html.push_str("<h2>Fit per frame</h2>\n");
    if flagged.iter().any(|&f| f) {
        html.push_str("<p class=\"note\">Shaded: flagged frames (see the table below).</p>\n");
    }
    let residual_kinds: BTreeSet<&String> = result
        .frames
        .iter()
        .flat_map(|f| f.residual_rms.keys())
        .collect();
    let residuals = residual_kinds
        .iter()
        .map(|kind| Series::per_frame(kind, result, |f| f.residual_rms.get(*kind).copied()))
        .collect();
    html.push_str(&per_frame(
        "plot-residuals",
        "Residual RMS per observation type",
        "RMS (F − L; m for joints)",
        residuals,
        YRange::FromZero,
    ));
    let points = vec![Series::per_frame("points", result, |f| {
        Some(f.points as f64)
    })];
    html.push_str(&per_frame(
        "plot-points",
        "3-D points used",
        "points",
        points,
        YRange::FromZero,
    ));
    let views = result
        .frames
        .iter()
        .map(|f| f.rays.len().max(f.iou.len()))
        .max()
        .unwrap_or(0)
        .max(result.cameras.len());
    let view_name = |k: usize| {
        result
            .cameras
            .get(k)
            .cloned()
            .unwrap_or_else(|| format!("view {k}"))
    };
    let rays = (0..views)
        .map(|k| {
            Series::per_frame(&format!("camera {}", view_name(k)), result, |f| {
                f.rays.get(k).map(|&r| r as f64)
            })
        })
        .collect();
    html.push_str(&per_frame(
        "plot-rays",
        "Silhouette rays used, per view",
        "rays",
        rays,
        YRange::FromZero,
    ));
    let iterations = vec![Series::per_frame("iterations", result, |f| {
        Some(f.iterations as f64)
    })];
    html.push_str(&per_frame(
        "plot-iterations",
        "Levenberg–Marquardt iterations of the tracking fit",
        "iterations",
        iterations,
        YRange::FromZero,
    ));
    let iou = (0..views)
        .map(|k| {
            Series::per_frame(&format!("camera {}", view_name(k)), result, |f| {
                f.iou.get(k).copied().flatten()
            })
        })
        .collect();
    let sources: BTreeSet<&str> = result.frames.iter().map(|f| f.iou_from.as_str()).collect();
    let against = match sources.iter().copied().collect::<Vec<_>>()[..] {
        ["masks"] => "against the masks".to_string(),
        ["points"] => {
            "against the views' point masks (a capture without masks: a ranking aid only)"
                .to_string()
        }
        [] => String::new(),
        ref other => format!("against {}", other.join(" and ")),
    };
    html.push_str(&per_frame(
        "plot-iou",
        format!("Silhouette IoU per view, {against}").trim_end_matches(", "),
        "IoU",
        iou,
        YRange::Fixed(0.0, 1.0),
    ));

    html.push_str("<h2>Joint angles</h2>\n<p class=\"note\">Degrees, one plot per limb.</p>\n");
    for (k, (title, names)) in angle_groups(model, result).into_iter().enumerate() {
        let series = names
            .iter()
            .map(|name| Series::per_frame(name, result, |f| f.angles_deg.get(name).copied()))
            .collect();
        html.push_str(&per_frame(
            &format!("plot-angles-{k}"),
            &title,
            "degrees",
            series,
            YRange::Data,
        ));
    }

    shape_section(&mut html, model, result);
    inferred_section(&mut html, result);
    measurements_section(&mut html, result);
    flagged_section(&mut html, result);
    thumbnail_section(&mut html, result, thumbnails)?;
    html.push_str("</body>\n</html>\n");
    Ok(html)
}

const HEAD_START: &str = "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n";

const STYLE: &str = "
body { font-family: sans-serif; margin: 1.5em auto; max-width: 64em; padding: 0 1em; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 2em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.5em 0; }
th, td { border: 1px solid #ddd; padding: 0.2em 0.6em; text-align: left; vertical-align: top; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
tr.flagged td, tr.flagged th { background: #fbe3e3; }
figure { margin: 1em 0; }
figure svg { max-width: 100%; height: auto; }
figcaption { font-size: 0.9em; }
.key { margin-right: 1em; white-space: nowrap; }
.warn { color: #d62728; font-weight: bold; }
.note { color: #555; font-size: 0.9em; }
table.thumbnails img { display: block; max-height: 240px; }
";

/// The header: what was captured, how it went, and how long it took.
fn header(html: &mut String, model: &Model, result: &ResultFile) {
    let n = result.frames.len();
    let trusted = result.frames.iter().filter(|f| f.trusted).count();
    let reinitialized = result.frames.iter().filter(|f| f.reinitialized).count();
    let _ = writeln!(
        html,
        "<h1>Capture report: model {}</h1>",
        escape(&result.model)
    );
    html.push_str("<table id=\"summary\">\n");
    let mut row = |key: &str, value: String| {
        let _ = writeln!(html, "<tr><th>{key}</th><td>{value}</td></tr>");
    };
    row("model", escape(&result.model));
    if result.model != model.name {
        row(
            "note",
            format!(
                "<span class=\"warn\">read with model {}: limbs and bounds are that model's</span>",
                escape(&model.name)
            ),
        );
    }
    row("up axis", escape(&result.up));
    row(
        "cameras",
        format!(
            "{} ({})",
            result.cameras.len(),
            escape(&result.cameras.join(", "))
        ),
    );
    row("frames", n.to_string());
    row("trusted", format!("{trusted} of {n}"));
    let flagged = n - result.frames.iter().filter(|f| f.flags.is_empty()).count();
    row(
        "flagged",
        if flagged > 0 {
            format!("<span class=\"warn\">{flagged}</span>")
        } else {
            "0".into()
        },
    );
    row("re-initialized", reinitialized.to_string());
    let init = &result.initialization;
    row(
        "initialization",
        format!(
            "frame {}, score {}, {} hypotheses{}",
            escape(&init.frame),
            number(init.score),
            init.hypotheses.len(),
            init.clicks
                .as_ref()
                .map(|c| format!(", clicks from {}", escape(c)))
                .unwrap_or_default()
        ),
    );
    row("softcap", escape(&result.softcap));
    html.push_str("</table>\n");

    // The stages as the file names them, in its order, so a stage added later shows up
    // unasked.
    let stages = serde_json::to_string(&result.timings_s)
        .and_then(|t| serde_json::from_str::<Stages>(&t))
        .map(|s| s.0)
        .unwrap_or_default();
    if !stages.is_empty() {
        html.push_str(
            "<h2>Timings</h2>\n<table id=\"timings\">\n\
             <tr><th>stage</th><th>total (s)</th><th>per frame (s)</th></tr>\n",
        );
        for (stage, s) in &stages {
            let _ = writeln!(
                html,
                "<tr><td>{}</td><td class=\"num\">{:.2}</td><td class=\"num\">{:.3}</td></tr>",
                escape(stage.trim_end_matches("_s").replace('_', " ").as_str()),
                s,
                s / n.max(1) as f64
            );
        }
        html.push_str("</table>\n");
    }
    if !result.notes.is_empty() {
        html.push_str("<h2>Notes</h2>\n<ul id=\"notes\">\n");
        for note in &result.notes {
            let _ = writeln!(html, "<li>{}</li>", escape(note));
        }
        html.push_str("</ul>\n");
    }
    if !result.sequence_flags.is_empty() {
        html.push_str("<h2>Sequence flags</h2>\n<ul id=\"sequence-flags\">\n");
        for flag in &result.sequence_flags {
            let _ = writeln!(
                html,
                "<li class=\"warn\">{}</li>",
                escape(&flag.to_string())
            );
        }
        html.push_str("</ul>\n");
    }
}

/// The numbers of a JSON object in the object's order (a `BTreeMap` would sort them).
struct Stages(Vec<(String, f64)>);

impl<'de> serde::Deserialize<'de> for Stages {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Entries;
        impl<'de> serde::de::Visitor<'de> for Entries {
            type Value = Stages;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("an object")
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(
                self,
                mut map: A,
            ) -> Result<Stages, A::Error> {
                let mut entries = Vec::new();
                while let Some((k, v)) = map.next_entry::<String, serde_json::Value>()? {
                    if let Some(v) = v.as_f64() {
                        entries.push((k, v));
                    }
                }
                Ok(Stages(entries))
            }
        }
        d.deserialize_map(Entries)
    }
}

/// One line of a per-frame plot; `None` where a frame has no value.
struct Series {
    name: String,
    values: Vec<Option<f64>>,
}

impl Series {
    /// One value per frame of `result`.
    fn per_frame(
        name: &str,
        result: &ResultFile,
        value: impl Fn(&ResultFrame) -> Option<f64>,
    ) -> Series {
        Series {
            name: name.into(),
            values: result.frames.iter().map(value).collect(),
        }
    }
}

/// The vertical extent of a plot.
#[derive(Clone, Copy)]
enum YRange {
    /// From 0 to a little above the largest value (counts, RMS).
    FromZero,
    /// The values' extent, padded.
    Data,
    /// Always this (IoU).
    Fixed(f64, f64),
}

/// A plot with its caption and an HTML key of its series' colours (drawn beside the
/// plot, not over the data, and readable for any number of series).
fn figure(id: &str, title: &str, series: &[Series], svg: Result<String, String>) -> String {
    let mut out = String::from("<figure>\n");
    match svg {
        Ok(svg) => out.push_str(&svg),
        Err(e) => {
            let _ = write!(
                out,
                "<p class=\"warn\" id=\"{}\">plot not drawn: {}</p>",
                escape(id),
                escape(&e)
            );
        }
    }
    let _ = write!(out, "\n<figcaption><b>{}</b>", escape(title));
    if series.len() > 1 {
        out.push_str("<br>");
        for (k, s) in series.iter().enumerate() {
            let c = SERIES[k % SERIES.len()];
            let _ = write!(
                out,
                "<span class=\"key\" style=\"color:#{:02x}{:02x}{:02x}\">■ {}</span> ",
                c.0,
                c.1,
                c.2,
                escape(&s.name)
            );
        }
    }
    out.push_str("</figcaption>\n</figure>\n");
    out
}

/// An SVG plot of `series` over the frames (x: frame index, labelled by name), flagged
/// frames shaded, with `id` on its root element.
fn frame_plot(
    id: &str,
    title: &str,
    y_desc: &str,
    frames: &[String],
    flagged: &[bool],
    series: &[Series],
    y_range: YRange,
) -> Result<String, String> {
    let n = frames.len().max(1);
    let x = -0.5..n as f64 - 0.5;
    let finite = || {
        series
            .iter()
            .flat_map(|s| s.values.iter().flatten())
            .copied()
            .filter(|v| v.is_finite())
    };
    let (lo, hi) = finite().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    let y = match y_range {
        YRange::Fixed(a, b) => a..b,
        _ if lo > hi => 0.0..1.0,
        YRange::FromZero => lo.min(0.0)..if hi > 0.0 { hi * 1.08 } else { 1.0 },
        YRange::Data => {
            let pad = ((hi - lo) * 0.08).max(1.0);
            lo - pad..hi + pad
        }
    };
    svg_plot(id, PLOT_SIZE, |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(title, ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(34)
            .y_label_area_size(64)
            .build_cartesian_2d(x.clone(), y.clone())
            .map_err(text)?;
        let labels = frames.len().clamp(1, 12);
        let name_of = |v: &f64| {
            let i = v.round();
            if (v - i).abs() < 1e-6 && i >= 0.0 {
                frames.get(i as usize).cloned().unwrap_or_default()
            } else {
                String::new()
            }
        };
        chart
            .configure_mesh()
            .x_labels(labels)
            .x_label_formatter(&name_of)
            .y_labels(6)
            .y_label_formatter(&|v| tick(*v, &y))
            .y_desc(y_desc)
            .light_line_style(WHITE.mix(0.0))
            .draw()
            .map_err(text)?;
        // Runs of flagged frames as bands behind the data.
        let mut bands = Vec::new();
        let mut k = 0;
        while k < flagged.len() {
            if flagged[k] {
                let start = k;
                while k < flagged.len() && flagged[k] {
                    k += 1;
                }
                bands.push(start..k);
            } else {
                k += 1;
            }
        }
        chart
            .draw_series(bands.iter().map(|r: &Range<usize>| {
                Rectangle::new(
                    [(r.start as f64 - 0.5, y.start), (r.end as f64 - 0.5, y.end)],
                    FLAGGED.filled(),
                )
            }))
            .map_err(text)?;
        for (k, s) in series.iter().enumerate() {
            let colour = SERIES[k % SERIES.len()];
            let value = |i: usize| s.values.get(i).copied().flatten().filter(|v| v.is_finite());
            // Lines through consecutive values; gaps where a frame has none.
            let mut i = 0;
            while i < s.values.len() {
                let run: Vec<(f64, f64)> = (i..s.values.len())
                    .map_while(|j| value(j).map(|v| (j as f64, v)))
                    .collect();
                i += run.len().max(1);
                if run.len() > 1 {
                    chart
                        .draw_series(LineSeries::new(run, colour.stroke_width(2)))
                        .map_err(text)?;
                }
            }
            // Dots where a frame can be told apart, and wherever a value stands alone.
            let dots = (0..s.values.len()).filter_map(|i| {
                let alone = i.checked_sub(1).and_then(value).is_none() && value(i + 1).is_none();
                (frames.len() <= 120 || alone)
                    .then(|| value(i).map(|v| Circle::new((i as f64, v), 3, colour.filled())))
                    .flatten()
            });
            chart.draw_series(dots).map_err(text)?;
        }
        Ok(())
    })
}

/// Runs `draw` on an SVG canvas of `size` and returns the SVG text with `id` on its root.
fn svg_plot(
    id: &str,
    size: (u32, u32),
    draw: impl FnOnce(&DrawingArea<SVGBackend<'_>, Shift>) -> Result<(), String>,
) -> Result<String, String> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        root.fill(&WHITE).map_err(text)?;
        draw(&root)?;
        root.present().map_err(text)?;
    }
    match svg.find("<svg") {
        Some(at) => {
            svg.insert_str(at + 4, &format!(" id=\"{}\"", escape(id)));
            Ok(svg)
        }
        None => Err("the plotting backend wrote no SVG".into()),
    }
}

/// A tick label on an axis spanning `range`: as many decimals as the span needs (counts
/// and degrees whole, IoU and residuals to hundredths).
fn tick(v: f64, range: &Range<f64>) -> String {
    let span = (range.end - range.start).abs();
    let decimals = if span >= 10.0 {
        0
    } else if span >= 1.0 {
        1
    } else if span >= 0.1 {
        2
    } else {
        3
    };
    format!("{v:.decimals$}")
}

fn text(e: impl std::fmt::Display) -> String {
    e.to_string()
}

/// The angles of the result grouped by limb, in the model's joint order: a limb is a
/// chain of joints below a branching joint (or the root), e.g. clavicle → hand, with the
/// root and each branching joint starting their own. Angles of joints the model lacks
/// are grouped by the joint name before the `.`.
fn angle_groups(model: &Model, result: &ResultFile) -> Vec<(String, Vec<String>)> {
    let names: BTreeSet<&String> = result
        .frames
        .iter()
        .flat_map(|f| f.angles_deg.keys())
        .collect();
    let skeleton = model.skeleton();
    let joints = skeleton.joints();
    let children = |j: usize| joints.iter().filter(|c| c.parent == Some(j)).count();
    let limb_of = |mut j: usize| {
        while let Some(p) = joints[j].parent {
            if children(p) != 1 || joints[p].parent.is_none() {
                break;
            }
            j = p;
        }
        j
    };
    // Keyed by (the limb's first joint in model order, or past them for unknown ones).
    let mut groups: BTreeMap<(usize, String), Vec<(usize, String)>> = BTreeMap::new();
    let layout = model.layout();
    for name in names {
        let joint = name.split_once('.').map_or(name.as_str(), |(j, _)| j);
        let order = layout.index_of(name).unwrap_or(usize::MAX);
        let key = match skeleton.joint_index(joint) {
            Some(j) => {
                let top = limb_of(j);
                (top, joints[top].name.clone())
            }
            None => (usize::MAX, joint.to_string()),
        };
        groups.entry(key).or_default().push((order, name.clone()));
    }
    groups
        .into_iter()
        .map(|((top, top_name), mut angles)| {
            angles.sort();
            let names: Vec<String> = angles.into_iter().map(|(_, n)| n).collect();
            let mut members: Vec<&str> = Vec::new();
            for n in &names {
                let j = n.split_once('.').map_or(n.as_str(), |(j, _)| j);
                if !members.contains(&j) {
                    members.push(j);
                }
            }
            let title = if top == usize::MAX || members.is_empty() {
                top_name
            } else if members.len() == 1 {
                members[0].to_string()
            } else {
                format!("{} → {}", members[0], members[members.len() - 1])
            };
            (title, names)
        })
        .collect()
}

/// Whether a coefficient `value` within `[lower, upper]` is on a bound or outside.
fn bound_status(value: f64, lower: f64, upper: f64) -> Option<&'static str> {
    if value < lower - ON_BOUND || value > upper + ON_BOUND {
        Some("out of bounds")
    } else if (value - lower).abs() <= ON_BOUND || (value - upper).abs() <= ON_BOUND {
        Some("on bound")
    } else {
        None
    }
}

/// The shape coefficients against their bounds: a plot (log scale, 1 = the model file's
/// size) and a table.
fn shape_section(html: &mut String, model: &Model, result: &ResultFile) {
    html.push_str("<h2>Shape</h2>\n");
    if result.shape.is_empty() {
        html.push_str("<p>No shape coefficients.</p>\n");
        return;
    }
    let layout = model.layout();
    // (name, value, lower, upper), in the model's layout order where it has them.
    let mut rows: Vec<(usize, &String, f64, f64, f64)> = result
        .shape
        .iter()
        .map(|(name, &value)| match layout.index_of(name) {
            Some(i) if i >= layout.pose_len() => {
                (i, name, value, layout.lower()[i], layout.upper()[i])
            }
            _ => (usize::MAX, name, value, SHAPE_MIN, SHAPE_MAX),
        })
        .collect();
    rows.sort_by(|a, b| (a.0, a.1).cmp(&(b.0, b.1)));
    let n = rows.len() as u32;
    let positive = |v: f64| v.is_finite() && v > 0.0;
    let (lo, hi) = rows
        .iter()
        .flat_map(|r| [r.2, r.3, r.4, 1.0])
        .filter(|&v| positive(v))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    let (lo, hi) = (lo / 1.3, hi * 1.3);
    let svg = svg_plot("plot-shape", (PLOT_SIZE.0, 60 + 18 * n), |root| {
        let mut chart = ChartBuilder::on(root)
            .caption("Shape coefficients and their bounds", ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(170)
            .build_cartesian_2d(
                (lo..hi).log_scale().with_key_points(
                    [0.1, 0.2, 0.3, 0.5, 0.7, 1.0, 1.5, 2.0, 3.0, 5.0, 7.0, 10.0]
                        .into_iter()
                        .filter(|v| (lo..=hi).contains(v))
                        .collect(),
                ),
                (0..n).into_segmented(),
            )
            .map_err(text)?;
        // Row k from the top is coefficient k.
        let at = |k: usize| SegmentValue::CenterOf(n - 1 - k as u32);
        let label = |v: &SegmentValue<u32>| match v {
            SegmentValue::CenterOf(i) if *i < n => rows[(n - 1 - i) as usize].1.clone(),
            _ => String::new(),
        };
        chart
            .configure_mesh()
            .y_labels(n as usize)
            .y_label_formatter(&label)
            .x_desc("coefficient (1 = as in the model file; log scale)")
            .light_line_style(WHITE.mix(0.0))
            .draw()
            .map_err(text)?;
        let clamp = |v: f64| if positive(v) { v.clamp(lo, hi) } else { lo };
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(1.0, SegmentValue::Exact(0)), (1.0, SegmentValue::Last)],
                BLACK.mix(0.3),
            )))
            .map_err(text)?;
        for (k, &(_, _, value, lower, upper)) in rows.iter().enumerate() {
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(clamp(lower), at(k)), (clamp(upper), at(k))],
                    RGBColor(190, 190, 190).stroke_width(5),
                )))
                .map_err(text)?;
            let status = bound_status(value, lower, upper);
            let colour = if status.is_some() { WARNING } else { SERIES[0] };
            chart
                .draw_series(std::iter::once(Circle::new(
                    (clamp(value), at(k)),
                    5,
                    colour.filled(),
                )))
                .map_err(text)?;
            if let Some(status) = status {
                // Beside the dot, on the side with room.
                let right = (clamp(value).ln() - lo.ln()) < (hi.ln() - clamp(value).ln());
                let (dx, h) = if right {
                    (9, HPos::Left)
                } else {
                    (-9, HPos::Right)
                };
                let style = ("sans-serif", 13)
                    .into_font()
                    .color(&WARNING)
                    .pos(Pos::new(h, VPos::Center));
                chart
                    .draw_series(std::iter::once(
                        EmptyElement::at((clamp(value), at(k)))
                            + Text::new(status.to_string(), (dx, 0), style),
                    ))
                    .map_err(text)?;
            }
        }
        Ok(())
    });
    html.push_str(&figure(
        "plot-shape",
        "Shape coefficients: dot, the fitted value; grey bar, its bounds",
        &[],
        svg,
    ));
    html.push_str(
        "<table id=\"shape\">\n<tr><th>coefficient</th><th>value</th><th>lower</th><th>upper</th><th></th></tr>\n",
    );
    for &(_, name, value, lower, upper) in &rows {
        let status = bound_status(value, lower, upper)
            .map(|s| format!("<span class=\"warn\">{s}</span>"))
            .unwrap_or_default();
        let _ = writeln!(
            html,
            "<tr><td>{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td>{status}</td></tr>",
            escape(name),
            number(value),
            number(lower),
            number(upper)
        );
    }
    html.push_str("</table>\n");
}

/// The joints no two views saw, per joint: in how many frames, and which (result.json
/// `inferred`): where the fit is the priors' and the neighbouring frames', not the
/// evidence's.
fn inferred_section(html: &mut String, result: &ResultFile) {
    let mut by_joint: std::collections::BTreeMap<&str, Vec<&str>> = Default::default();
    for f in &result.frames {
        for j in &f.inferred {
            by_joint
                .entry(j.as_str())
                .or_default()
                .push(f.name.as_str());
        }
    }
    html.push_str("<h2>Observed and inferred joints</h2>\n");
    if by_joint.is_empty() {
        html.push_str(
            "<p>Every joint was seen by at least two views in every frame (silhouette, keypoints or stereo points).</p>\n",
        );
        return;
    }
    html.push_str(
        "<p>A joint is <em>inferred</em> in a frame when fewer than two views see it (no silhouette rays graze its segments, no keypoints of it, no stereo points on it): its position there comes from the priors and the neighbouring frames.</p>\n<table id=\"inferred\">\n<tr><th>joint</th><th>frames inferred</th><th>which</th></tr>\n",
    );
    for (joint, frames) in &by_joint {
        let listed: Vec<&str> = frames.iter().take(12).copied().collect();
        let more = if frames.len() > listed.len() {
            ", …"
        } else {
            ""
        };
        let _ = writeln!(
            html,
            "<tr><td>{}</td><td class=\"num\">{} of {}</td><td>{}{more}</td></tr>",
            escape(joint),
            frames.len(),
            result.frames.len(),
            escape(&listed.join(", "))
        );
    }
    html.push_str("</table>\n");
}

/// The fitted body's measurements (result.json `measurements`): circumferences at the
/// model's levels, then every segment's length, volume, mass and centre of mass.
fn measurements_section(html: &mut String, result: &ResultFile) {
    let Some(m) = &result.measurements else {
        return;
    };
    html.push_str("<h2>Body measurements</h2>\n");
    let _ = writeln!(
        html,
        "<p>Measured on the fitted skin in the model's rest pose: circumferences as a tape reads them (the section's convex hull), volumes on a {:.0} mm grid. Whole body: {} l, {} kg{}.</p>",
        m.voxel_m * 1e3,
        number(m.body.volume_l),
        number(m.body.mass_kg),
        if (m.body.density_scale - 1.0).abs() > 1e-12 {
            format!(
                " (densities scaled by {} to the given mass)",
                number(m.body.density_scale)
            )
        } else {
            " (default segment densities)".to_string()
        }
    );
    if !m.circumferences.is_empty() {
        html.push_str(
            "<table id=\"circumferences\">\n<tr><th>level</th><th>circumference (cm)</th><th>breadth (cm)</th><th>depth (cm)</th></tr>\n",
        );
        for c in &m.circumferences {
            let _ = writeln!(
                html,
                "<tr><td>{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td></tr>",
                escape(&c.name),
                number(c.circumference_cm),
                number(c.breadth_cm),
                number(c.depth_cm)
            );
        }
        html.push_str("</table>\n");
    }
    html.push_str(
        "<table id=\"segments\">\n<tr><th>segment</th><th>length (cm)</th><th>volume (l)</th><th>mass (kg)</th></tr>\n",
    );
    for seg in &m.segments {
        let _ = writeln!(
            html,
            "<tr><td>{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td></tr>",
            escape(&seg.name),
            number(seg.length_cm),
            number(seg.volume_l),
            number(seg.mass_kg)
        );
    }
    html.push_str("</table>\n");
}

/// The flagged frames with their reasons.
fn flagged_section(html: &mut String, result: &ResultFile) {
    html.push_str("<h2>Flagged frames</h2>\n");
    let flagged: Vec<_> = result
        .frames
        .iter()
        .filter(|f| !f.flags.is_empty())
        .collect();
    if flagged.is_empty() {
        html.push_str("<p id=\"flagged\">None: every frame is trusted.</p>\n");
        return;
    }
    html.push_str(
        "<table id=\"flagged\">\n<tr><th>frame</th><th>why it is not trusted</th></tr>\n",
    );
    for f in flagged {
        let reasons: Vec<String> = f
            .flags
            .iter()
            .map(|flag| format!("<li>{}</li>", escape(&flag.to_string())))
            .collect();
        let _ = writeln!(
            html,
            "<tr class=\"flagged\"><td>{}</td><td><ul>{}</ul></td></tr>",
            escape(&f.name),
            reasons.concat()
        );
    }
    html.push_str("</table>\n");
}

/// The thumbnails in a grid, a row per frame (the result's order first) and a column
/// per camera.
fn thumbnail_section(
    html: &mut String,
    result: &ResultFile,
    thumbnails: &[Thumbnail],
) -> Result<(), IoError> {
    if thumbnails.is_empty() {
        return Ok(());
    }
    let mut frames: Vec<&str> = result.frames.iter().map(|f| f.name.as_str()).collect();
    let mut cameras: Vec<&str> = result.cameras.iter().map(String::as_str).collect();
    for t in thumbnails {
        if !frames.contains(&t.frame.as_str()) {
            frames.push(&t.frame);
        }
        if !cameras.contains(&t.camera.as_str()) {
            cameras.push(&t.camera);
        }
    }
    let frames: Vec<&str> = frames
        .into_iter()
        .filter(|f| thumbnails.iter().any(|t| t.frame == *f))
        .collect();
    let cameras: Vec<&str> = cameras
        .into_iter()
        .filter(|c| thumbnails.iter().any(|t| t.camera == *c))
        .collect();
    let flagged: BTreeSet<&str> = result
        .frames
        .iter()
        .filter(|f| !f.flags.is_empty())
        .map(|f| f.name.as_str())
        .collect();
    html.push_str(
        "<h2>Overlays</h2>\n<table class=\"thumbnails\" id=\"thumbnails\">\n<tr><th>frame</th>",
    );
    for c in &cameras {
        let _ = write!(html, "<th>camera {}</th>", escape(c));
    }
    html.push_str("</tr>\n");
    for f in &frames {
        let class = if flagged.contains(f) {
            " class=\"flagged\""
        } else {
            ""
        };
        let _ = write!(html, "<tr{class}><th>{}</th>", escape(f));
        for c in &cameras {
            html.push_str("<td>");
            if let Some(t) = thumbnails.iter().find(|t| t.frame == *f && t.camera == *c) {
                let _ = write!(
                    html,
                    "<img src=\"data:image/png;base64,{}\" alt=\"frame {}, camera {}\">",
                    thumbnail_base64(&t.png)?,
                    escape(f),
                    escape(c)
                );
            }
            html.push_str("</td>");
        }
        html.push_str("</tr>\n");
    }
    html.push_str("</table>\n");
    Ok(())
}

/// The picture at `path`, at most [`THUMBNAIL_HEIGHT`] tall, as base64 PNG.
fn thumbnail_base64(path: &Path) -> Result<String, IoError> {
    let picture = image::ImageReader::open(path)
        .map_err(|e| IoError::os(path, e))?
        .with_guessed_format()
        .map_err(|e| IoError::os(path, e))?
        .decode()
        .map_err(|e| match e {
            image::ImageError::IoError(e) => IoError::os(path, e),
            e => IoError::format(path, format!("cannot read the picture: {e}")),
        })?
        .to_rgb8();
    let (w, h) = picture.dimensions();
    let picture = if h > THUMBNAIL_HEIGHT {
        let width = ((w as f64 * THUMBNAIL_HEIGHT as f64 / h as f64).round() as u32).max(1);
        image::imageops::resize(
            &picture,
            width,
            THUMBNAIL_HEIGHT,
            image::imageops::FilterType::Triangle,
        )
    } else {
        picture
    };
    let mut png = std::io::Cursor::new(Vec::new());
    picture
        .write_to(&mut png, image::ImageFormat::Png)
        .map_err(|e| IoError::format(path, format!("cannot encode the thumbnail: {e}")))?;
    Ok(base64::engine::general_purpose::STANDARD.encode(png.get_ref()))
}

/// `s` safe as HTML text and attribute values.
fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// A number for a table: three significant decimals.
fn number(v: f64) -> String {
    format!("{v:.3}")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A three-frame result of the human model: the second frame (named with markup)
    /// flagged, `thigh.width` on its lower bound.
    fn result() -> ResultFile {
        let frame = |name: &str, knee: f64, flags: &str| {
            format!(
                r#"{{ "name": "{name}", "translation_m": [0.0, 0.0, 0.9],
                  "angles_deg": {{ "pelvis.y": 5.0, "l_thigh.x": {hip}, "l_shin.x": {knee},
                                   "l_upper_arm.z": -40.0 }},
                  "joints_m": {{ "pelvis": [0.0, 0.0, 0.9] }},
                  "points": 11872, "points_from": "stereo", "rays": [310, 305],
                  "iou": [0.91, null], "iou_from": "masks", "inliers": 0.83,
                  "residual_rms": {{ "points": 0.08, "silhouette": 0.11 }},
                  "iterations": 12, "reinitialized": false, "trusted": {trusted},
                  "flags": [{flags}] }}"#,
                hip = -knee / 2.0,
                trusted = flags.is_empty(),
            )
        };
        let frames = [
            frame("000000", 10.0, ""),
            frame(
                "f<1>&",
                25.0,
                r#"{ "kind": "silhouette_mismatch", "camera": "02", "iou": 0.55, "needed": 0.6 }"#,
            ),
            frame("000002", 40.0, ""),
        ]
        .join(",");
        let text = format!(
            r#"{{ "format": "softcap-result", "version": 1, "softcap": "0.1.0",
              "model": "human", "up": "z", "cameras": ["01", "02"],
              "shape": {{ "pelvis.length": 1.02, "thigh.width": 0.4004, "chest.width": 0.97 }},
              "frames": [{frames}],
              "initialization": {{ "frame": "000000", "clicks": null, "score": 0.82,
                                   "hypotheses": [ {{ "start": "rest", "yaw_deg": 0.0, "score": 0.82 }} ] }},
              "sequence_flags": [], "notes": ["masks from <segmenter>"],
              "timings_s": {{ "stereo_s": 4.1, "silhouettes_s": 0.5, "initialization_s": 2.0,
                              "tracking_s": 3.0, "global_fit_s": 1.0, "refinement_s": 0.5,
                              "scoring_s": 0.2, "total_s": 11.3 }} }}"#
        );
        serde_json::from_str(&text).unwrap()
    }

    /// Every `<svg …>…</svg>` of `html`, parsed; their root ids.
    fn svg_ids(html: &str) -> Vec<String> {
        assert_eq!(html.matches("<svg").count(), html.matches("</svg>").count());
        let mut ids = Vec::new();
        let mut rest = html;
        while let Some(start) = rest.find("<svg") {
            let end = rest[start..].find("</svg>").unwrap() + start + "</svg>".len();
            let doc = roxmltree::Document::parse(&rest[start..end])
                .unwrap_or_else(|e| panic!("SVG does not parse: {e}"));
            assert_eq!(doc.root_element().tag_name().name(), "svg");
            ids.push(doc.root_element().attribute("id").unwrap().to_string());
            rest = &rest[end..];
        }
        ids
    }

    fn scratch(what: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("softcap-report-{what}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn every_quantity_has_a_plot_and_every_svg_parses() {
        let html = report_html(&Model::human(), &result(), &[]).unwrap();
        let ids = svg_ids(&html);
        for id in [
            "plot-residuals",
            "plot-points",
            "plot-rays",
            "plot-iterations",
            "plot-iou",
            "plot-angles-0",
            "plot-shape",
        ] {
            assert_eq!(
                ids.iter().filter(|i| *i == id).count(),
                1,
                "{id} in {ids:?}"
            );
        }
        assert!(!html.contains("plot not drawn"));
        // Axis labels are text, laid out by the browser.
        assert!(html.contains("<text"));
        assert!(html.contains("against the masks"));
        // The header: counts, timings, initialization, notes.
        assert!(html.contains("2 of 3"));
        let timings = &html[html.find("<table id=\"timings\"").unwrap()..];
        let stereo = timings.find("<td>stereo</td>").unwrap();
        let global = timings.find("<td>global fit</td>").unwrap();
        let total = timings.find("<td>total</td>").unwrap();
        assert!(stereo < global && global < total, "in the file's order");
        assert!(html.contains("score 0.820"));
        // Offline: no script, nothing fetched.
        assert!(!html.contains("<script"));
        assert!(!html.contains("src=\"http") && !html.contains("href=\"http"));
        assert!(!html.contains("url("));
    }

    #[test]
    fn angles_are_plotted_by_limb() {
        let groups = angle_groups(&Model::human(), &result());
        let names: Vec<Vec<&str>> = groups
            .iter()
            .map(|(_, n)| n.iter().map(String::as_str).collect())
            .collect();
        assert_eq!(
            names,
            [
                vec!["pelvis.y"],
                vec!["l_thigh.x", "l_shin.x"],
                vec!["l_upper_arm.z"]
            ]
        );
        assert_eq!(groups[1].0, "l_thigh → l_shin");
        assert_eq!(groups[2].0, "l_upper_arm");
    }

    #[test]
    fn flagged_frames_are_listed_with_their_reasons_and_shaded() {
        let html = report_html(&Model::human(), &result(), &[]).unwrap();
        let table = &html[html.find("<table id=\"flagged\"").unwrap()..];
        let table = &table[..table.find("</table>").unwrap()];
        assert!(table.contains("f&lt;1&gt;&amp;"));
        assert!(table.contains("camera 02: silhouette IoU 0.55 (need 0.60)"));
        assert!(!table.contains("000000") && !table.contains("000002"));
        // Shaded on the per-frame plots.
        let band = format!(
            "fill=\"#{:02X}{:02X}{:02X}\"",
            FLAGGED.0, FLAGGED.1, FLAGGED.2
        );
        let residuals = &html[html.find("id=\"plot-residuals\"").unwrap()..];
        assert!(
            residuals[..residuals.find("</svg>").unwrap()].contains(&band),
            "no {band}"
        );
    }

    #[test]
    fn inferred_joints_are_listed_with_their_frames() {
        let mut r = result();
        let html = report_html(&Model::human(), &r, &[]).unwrap();
        assert!(html.contains("Every joint was seen by at least two views"));
        r.frames[0].inferred = vec!["l_hand".into()];
        r.frames[2].inferred = vec!["l_hand".into(), "l_forearm".into()];
        let html = report_html(&Model::human(), &r, &[]).unwrap();
        let table = &html[html.find("<table id=\"inferred\"").unwrap()..];
        let table = &table[..table.find("</table>").unwrap()];
        assert!(
            table.contains("<td>l_hand</td><td class=\"num\">2 of 3</td><td>000000, 000002</td>")
        );
        assert!(table.contains("<td>l_forearm</td><td class=\"num\">1 of 3</td><td>000002</td>"));
    }

    #[test]
    fn a_coefficient_on_its_bound_is_marked() {
        let html = report_html(&Model::human(), &result(), &[]).unwrap();
        let plot = &html[html.find("id=\"plot-shape\"").unwrap()..];
        let plot = &plot[..plot.find("</svg>").unwrap()];
        assert_eq!(plot.matches("on bound").count(), 1);
        assert!(plot.contains("thigh.width"));
        let table = &html[html.find("<table id=\"shape\"").unwrap()..];
        let table = &table[..table.find("</table>").unwrap()];
        let row = table.lines().find(|l| l.contains("thigh.width")).unwrap();
        assert!(row.contains("on bound"), "{row}");
        assert_eq!(table.matches("on bound").count(), 1);
        assert_eq!(bound_status(1.0, SHAPE_MIN, SHAPE_MAX), None);
        assert_eq!(
            bound_status(SHAPE_MAX - 5e-4, SHAPE_MIN, SHAPE_MAX),
            Some("on bound")
        );
        assert_eq!(
            bound_status(0.1, SHAPE_MIN, SHAPE_MAX),
            Some("out of bounds")
        );
    }

    #[test]
    fn body_measurements_are_tabled_when_the_result_has_them() {
        let model = Model::human();
        let mut file = result();
        let html = report_html(&model, &file, &[]).unwrap();
        assert!(!html.contains("Body measurements"));
        let options = crate::measure::MeasureOptions {
            voxel: 0.012,
            ..Default::default()
        };
        file.measurements =
            Some(crate::measure::measure(&model, &model.neutral_shape(), &options).unwrap());
        let html = report_html(&model, &file, &[]).unwrap();
        let table = &html[html.find("<table id=\"circumferences\"").unwrap()..];
        let table = &table[..table.find("</table>").unwrap()];
        for level in model.measure_levels() {
            assert!(
                table.contains(&format!("<td>{}</td>", level.name)),
                "{}",
                level.name
            );
        }
        let segments = &html[html.find("<table id=\"segments\"").unwrap()..];
        assert_eq!(
            segments[..segments.find("</table>").unwrap()]
                .matches("<tr><td>")
                .count(),
            model.segments().len()
        );
    }

    #[test]
    fn text_from_the_result_is_escaped() {
        let html = report_html(&Model::human(), &result(), &[]).unwrap();
        assert!(!html.contains("f<1>"));
        assert!(html.contains("f&lt;1&gt;&amp;"));
        assert!(!html.contains("<segmenter>"));
        assert!(html.contains("masks from &lt;segmenter&gt;"));
        assert_eq!(escape("a<b>&\"'"), "a&lt;b&gt;&amp;&quot;&#39;");
    }

    #[test]
    fn thumbnails_are_embedded_downscaled() {
        let dir = scratch("thumbnails");
        let png = dir.join("01-000000.png");
        image::RgbImage::from_pixel(100, 480, image::Rgb([10, 200, 30]))
            .save(&png)
            .unwrap();
        let thumbnails = [
            Thumbnail {
                frame: "000000".into(),
                camera: "01".into(),
                png: png.clone(),
            },
            Thumbnail {
                frame: "f<1>&".into(),
                camera: "02".into(),
                png: png.clone(),
            },
        ];
        let html = report_html(&Model::human(), &result(), &thumbnails).unwrap();
        assert_eq!(html.matches("src=\"data:image/png;base64,").count(), 2);
        let start = html.find("data:image/png;base64,").unwrap() + "data:image/png;base64,".len();
        let end = start + html[start..].find('"').unwrap();
        let bytes = base64::engine::general_purpose::STANDARD
            .decode(&html[start..end])
            .unwrap();
        let thumbnail = image::load_from_memory(&bytes).unwrap();
        assert_eq!(
            (thumbnail.width(), thumbnail.height()),
            (50, THUMBNAIL_HEIGHT)
        );
        assert!(html.contains("alt=\"frame f&lt;1&gt;&amp;, camera 02\""));

        // A thumbnail that is not there is an error naming it.
        let missing = dir.join("missing.png");
        let err = report_html(
            &Model::human(),
            &result(),
            &[Thumbnail {
                frame: "000000".into(),
                camera: "01".into(),
                png: missing.clone(),
            }],
        )
        .unwrap_err();
        assert!(
            err.to_string().contains(&missing.display().to_string()),
            "{err}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn write_report_writes_the_file_atomically_and_names_a_bad_path() {
        let dir = scratch("write");
        let path = dir.join("out").join("report.html");
        let (model, result) = (Model::human(), result());
        write_report(&path, &model, &result, &[]).unwrap();
        let written = std::fs::read_to_string(&path).unwrap();
        assert_eq!(written, report_html(&model, &result, &[]).unwrap());
        assert!(written.starts_with("<!DOCTYPE html>") && written.ends_with("</html>\n"));
        // Only the report: no temporary file left beside it.
        let entries: Vec<_> = std::fs::read_dir(dir.join("out")).unwrap().collect();
        assert_eq!(entries.len(), 1);

        // A folder where the file should go cannot be replaced: the error names it, and
        // nothing is left behind.
        let occupied = dir.join("occupied");
        std::fs::create_dir_all(occupied.join("inside")).unwrap();
        let err = write_report(&occupied, &model, &result, &[]).unwrap_err();
        assert!(
            matches!(err, IoError::Os { ref path, .. } if *path == occupied),
            "{err}"
        );
        assert!(err.to_string().contains(&occupied.display().to_string()));
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 2);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
