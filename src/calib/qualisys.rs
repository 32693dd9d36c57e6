//! Qualisys Track Manager calibration exports (`.qca.txt`, XML).
//!
//! The file is `<calibration>` → `<cameras>` → one `<camera>` per camera, each with
//! these children (other elements and attributes are ignored):
//!
//! ```text
//! <camera active="1" serial="cam01" …>
//!   <fov_video left="0" top="0" right="1087" bottom="1919"/>
//!   <transform x="…" y="…" z="…" r11="…" r12="…" … r33="…"/>
//!   <intrinsic focalLengthU="…" focalLengthV="…" centerPointU="…" centerPointV="…"
//!              radialDistortion1="…" radialDistortion2="…" radialDistortion3="…"
//!              tangentalDistortion1="…" tangentalDistortion2="…" skew="0"
//!              sensorMinU="…" sensorMaxU="…" sensorMinV="…" sensorMaxV="…"/>
//! </camera>
//! ```
//!
//! Conventions, checked against Pose2Sim's conversion of the same file (the integration
//! test `tests/calib_formats.rs` holds the numbers):
//!
//! * **Name**: the camera's `serial` attribute.
//! * **Intrinsics** are in 1/64 pixel: `fx = focalLengthU / 64`, `fy = focalLengthV / 64`,
//!   `cx = centerPointU / 64 − fov_video.left`, `cy = centerPointV / 64 − fov_video.top`
//!   (the principal point is on the sensor; the video image is the `fov_video` window of
//!   it). No flip of the principal point. `skew` must be 0.
//! * **Distortion**: `radialDistortion1..3` and `tangentalDistortion1..2` (sic) are
//!   OpenCV's k1, k2, k3, p1, p2 as they are, *not* divided by 64. (Some Pose2Sim
//!   versions divide them by 64 when they convert a `.qca.txt` to TOML; their k1 is then
//!   about −0.0007 where a checkerboard calibration of the same lens gives −0.05. Where
//!   both a `.qca.txt` and such a converted TOML exist, the `.qca.txt`'s distortion is
//!   the one to trust.)
//! * **Pose**: `x, y, z` is the camera centre `C` in the world, in **millimetres**;
//!   `r11 … r33` (row `i`, column `j`) is a rotation `R_q` whose camera axes point
//!   right, up and backwards. The OpenCV world → camera rotation is
//!   `R = diag(1, −1, −1) · R_q` (rows 2 and 3 negated) and `t = −R · C / 1000` metres.
//!   `R_q` must be orthonormal to 1e-5 (QTM writes it with limited precision); it is
//!   then made exactly orthonormal.
//! * **Image size**: `fov_video` `(right − left + 1) × (bottom − top + 1)`; without
//!   `fov_video`, the sensor's `(sensorMaxU − sensorMinU) / 64 + 1` by the same in V;
//!   without either, none.
//! * **Inactive cameras** (`active="0"`) are left out: QTM does not calibrate a camera
//!   that is switched off, so its values are not this calibration's, and a capture
//!   needs images of every camera of its calibration. A camera without `active` counts
//!   as active.
//!
//! The XML is parsed with the `roxmltree` crate (a small, non-validating, read-only
//! parser that keeps every node's position, so errors name the line); the
//! interpretation above is this module's own.

use std::path::Path;

use nalgebra::{Matrix3, Rotation3, Vector3};
use roxmltree::{Document, Node};

use super::{CalibError, Calibration, NamedCamera};
use crate::camera::{Camera, CameraError};
use crate::io::IoError;

/// Qualisys stores pixel quantities in 1/64 pixel.
const SUBPIXELS: f64 = 64.0;
/// Largest |R_qᵀR_q − I| entry accepted for `<transform>`'s rotation.
const QCA_ORTHONORMALITY: f64 = 1e-5;
/// Largest image side accepted, pixels.
const MAX_IMAGE_SIDE: f64 = 1_000_000.0;

/// Reads a Qualisys `.qca.txt` calibration (see the [module](self) docs).
pub fn read_qualisys(path: &Path) -> Result<Calibration, CalibError> {
    let text = std::fs::read_to_string(path).map_err(|e| IoError::os(path, e))?;
    parse_qualisys(&text, path)
}

/// Parses the text of a Qualisys `.qca.txt` calibration (see [`read_qualisys`]); `path`
/// names it in errors.
pub fn parse_qualisys(text: &str, path: &Path) -> Result<Calibration, CalibError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let doc = Document::parse(text).map_err(|e| CalibError::Syntax {
        path: path.to_path_buf(),
        line: e.pos().row as usize,
        message: format!("not a Qualisys calibration (.qca.txt is XML): {e}"),
    })?;
    let root = doc.root_element();
    if !root.has_tag_name("calibration") {
        return Err(CalibError::Syntax {
            path: path.to_path_buf(),
            line: line(&doc, root.range().start),
            message: format!(
                "not a Qualisys calibration: the root element is `<{}>`, expected `<calibration>`",
                root.tag_name().name()
            ),
        });
    }
    let Some(cameras) = root.children().find(|n| n.has_tag_name("cameras")) else {
        return Err(CalibError::MissingField {
            path: path.to_path_buf(),
            field: "<cameras>".into(),
        });
    };
    let mut out: Vec<NamedCamera> = Vec::new();
    let mut sizes = Vec::new();
    let mut lines: Vec<usize> = Vec::new();
    for (index, node) in cameras
        .children()
        .filter(|n| n.has_tag_name("camera"))
        .enumerate()
    {
        let ctx = Ctx {
            doc: &doc,
            path,
            camera: format!("#{}", index + 1),
        };
        let Some(serial) = node.attribute("serial") else {
            return Err(ctx.missing(node, "serial", "attribute `serial` (the camera's name)"));
        };
        let ctx = Ctx {
            camera: serial.to_string(),
            ..ctx
        };
        if let Some(message) = super::bad_camera_name(serial) {
            return Err(ctx.bad(node, "serial", message));
        }
        match node.attribute("active").map(str::trim) {
            None | Some("1") | Some("true") => {}
            Some("0") | Some("false") => continue,
            Some(other) => {
                return Err(ctx.bad(
                    node,
                    "active",
                    format!("`{other}`: expected 1 (active) or 0 (left out)"),
                ));
            }
        }
        let at = line(&doc, node.range().start);
        if let Some(i) = out.iter().position(|c| c.name == serial) {
            return Err(ctx.bad(
                node,
                "serial",
                format!("camera name used twice (first at line {})", lines[i]),
            ));
        }
        let (camera, size) = camera(&ctx, node)?;
        out.push(NamedCamera {
            name: serial.to_string(),
            camera,
        });
        sizes.push(size);
        lines.push(at);
    }
    if out.is_empty() {
        return Err(CalibError::BadField {
            path: path.to_path_buf(),
            field: "<cameras>".into(),
            message: "no active `<camera>`: the calibration has no cameras to use".into(),
        });
    }
    Ok(Calibration::new(out).with_image_sizes(sizes))
}

fn line(doc: &Document, pos: usize) -> usize {
    doc.text_pos_at(pos).row as usize
}

/// The file and camera errors name.
struct Ctx<'d, 'i> {
    doc: &'d Document<'i>,
    path: &'d Path,
    camera: String,
}

impl Ctx<'_, '_> {
    fn bad(&self, node: Node, field: &str, message: String) -> CalibError {
        let pos = node
            .attributes()
            .find(|a| a.name() == field)
            .map_or(node.range().start, |a| a.range().start);
        CalibError::CameraField {
            path: self.path.to_path_buf(),
            line: line(self.doc, pos),
            camera: self.camera.clone(),
            field: field_name(node, field),
            message,
        }
    }

    fn missing(&self, node: Node, field: &str, what: &str) -> CalibError {
        CalibError::CameraField {
            path: self.path.to_path_buf(),
            line: line(self.doc, node.range().start),
            camera: self.camera.clone(),
            field: field_name(node, field),
            message: format!("missing {what}"),
        }
    }

    /// The attribute `name` of `node`, a finite number; `None` when absent.
    fn optional(&self, node: Node, name: &str) -> Result<Option<f64>, CalibError> {
        let Some(text) = node.attribute(name) else {
            return Ok(None);
        };
        match text.trim().parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(Some(v)),
            Ok(_) => Err(self.bad(node, name, format!("`{text}` is not a finite number"))),
            Err(_) => Err(self.bad(
                node,
                name,
                format!("`{text}` is not a number (write it like 1087 or -0.046183)"),
            )),
        }
    }

    fn number(&self, node: Node, name: &str) -> Result<f64, CalibError> {
        self.optional(node, name)?
            .ok_or_else(|| self.missing(node, name, &format!("attribute `{name}`")))
    }

    fn child<'a, 'i>(&self, camera: Node<'a, 'i>, tag: &str) -> Result<Node<'a, 'i>, CalibError> {
        camera
            .children()
            .find(|n| n.has_tag_name(tag))
            .ok_or_else(|| CalibError::CameraField {
                path: self.path.to_path_buf(),
                line: line(self.doc, camera.range().start),
                camera: self.camera.clone(),
                field: format!("<{tag}>"),
                message: format!("missing: every camera needs its `<{tag}>`"),
            })
    }
}

/// `<intrinsic> focalLengthU`, or `<camera> serial`.
fn field_name(node: Node, attribute: &str) -> String {
    format!("<{}> {attribute}", node.tag_name().name())
}

/// One image side from an inclusive pixel range, when it is a whole, positive count.
fn side(first: f64, last: f64) -> Option<u32> {
    let n = last - first + 1.0;
    ((1.0..=MAX_IMAGE_SIDE).contains(&n) && n.fract() == 0.0).then_some(n as u32)
}

fn camera(ctx: &Ctx, node: Node) -> Result<(Camera, Option<(u32, u32)>), CalibError> {
    let intrinsic = ctx.child(node, "intrinsic")?;
    let transform = ctx.child(node, "transform")?;
    let fov = node.children().find(|n| n.has_tag_name("fov_video"));

    // Image size and the offset of the video window on the sensor.
    let (mut left, mut top) = (0.0, 0.0);
    let size = match fov {
        Some(fov) => {
            left = ctx.number(fov, "left")?;
            top = ctx.number(fov, "top")?;
            let right = ctx.number(fov, "right")?;
            let bottom = ctx.number(fov, "bottom")?;
            let w = side(left, right).ok_or_else(|| {
                ctx.bad(
                    fov,
                    "right",
                    format!("left {left} to right {right} is not a whole number of pixels"),
                )
            })?;
            let h = side(top, bottom).ok_or_else(|| {
                ctx.bad(
                    fov,
                    "bottom",
                    format!("top {top} to bottom {bottom} is not a whole number of pixels"),
                )
            })?;
            Some((w, h))
        }
        None => {
            let u = (
                ctx.optional(intrinsic, "sensorMinU")?.unwrap_or(0.0),
                ctx.optional(intrinsic, "sensorMaxU")?,
            );
            let v = (
                ctx.optional(intrinsic, "sensorMinV")?.unwrap_or(0.0),
                ctx.optional(intrinsic, "sensorMaxV")?,
            );
            match (u, v) {
                ((u0, Some(u1)), (v0, Some(v1))) => {
                    side(u0 / SUBPIXELS, u1 / SUBPIXELS).zip(side(v0 / SUBPIXELS, v1 / SUBPIXELS))
                }
                _ => None,
            }
        }
    };

    let fx = ctx.number(intrinsic, "focalLengthU")? / SUBPIXELS;
    let fy = ctx.number(intrinsic, "focalLengthV")? / SUBPIXELS;
    let cx = ctx.number(intrinsic, "centerPointU")? / SUBPIXELS - left;
    let cy = ctx.number(intrinsic, "centerPointV")? / SUBPIXELS - top;
    let skew = ctx.optional(intrinsic, "skew")?.unwrap_or(0.0);
    if skew != 0.0 {
        return Err(ctx.bad(
            intrinsic,
            "skew",
            format!(
                "{skew}: a non-zero skew is not supported (its unit in .qca files is undocumented)"
            ),
        ));
    }
    for (name, f) in [("focalLengthU", fx), ("focalLengthV", fy)] {
        if f <= 0.0 {
            return Err(ctx.bad(
                intrinsic,
                name,
                format!("focal length {f} pixels: must be positive"),
            ));
        }
    }
    let k = Matrix3::new(fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0);
    let dist = [
        ctx.number(intrinsic, "radialDistortion1")?,
        ctx.number(intrinsic, "radialDistortion2")?,
        ctx.number(intrinsic, "tangentalDistortion1")?,
        ctx.number(intrinsic, "tangentalDistortion2")?,
        ctx.optional(intrinsic, "radialDistortion3")?.unwrap_or(0.0),
    ];

    let mut m = Matrix3::zeros();
    for i in 0..3 {
        for j in 0..3 {
            m[(i, j)] = ctx.number(transform, &format!("r{}{}", i + 1, j + 1))?;
        }
    }
    let centre_mm = Vector3::new(
        ctx.number(transform, "x")?,
        ctx.number(transform, "y")?,
        ctx.number(transform, "z")?,
    );
    let err = (m.transpose() * m - Matrix3::identity()).amax();
    let det = m.determinant();
    if err.is_nan() || err > QCA_ORTHONORMALITY || det <= 0.0 {
        return Err(ctx.bad(
            transform,
            "r11",
            format!(
                "r11 … r33 is not a rotation matrix (|RᵀR − I| = {err:e}, det = {det}): check the nine values"
            ),
        ));
    }
    let r_q = nearest_rotation(&m);
    let r = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0)) * r_q;
    let rotation = Rotation3::from_matrix_unchecked(r);
    let translation = -(r * centre_mm) / 1000.0;
    let camera = Camera::new(k, dist, rotation, translation).map_err(|e| match e {
        CameraError::SingularK { .. } => ctx.bad(intrinsic, "focalLengthU", e.to_string()),
        // Finite values all; a centre too far away to compute with.
        _ => ctx.bad(transform, "x", e.to_string()),
    })?;
    Ok((camera, size))
}

/// The rotation closest to `m` (Frobenius norm), for an `m` already within
/// [`QCA_ORTHONORMALITY`] of one with a positive determinant.
fn nearest_rotation(m: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = m.svd(true, true);
    match (svd.u, svd.v_t) {
        (Some(u), Some(v_t)) => {
            let r = u * v_t;
            if r.determinant() > 0.0 { r } else { *m }
        }
        _ => *m,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ONE: &str = r#"<?xml version='1.0' encoding='ASCII'?>
<calibration>
  <cameras>
    <camera active="1" serial="c1">
      <fov_video bottom="479" left="0" right="639" top="0"/>
      <transform r11="1" r12="0" r13="0" r21="0" r22="-1" r23="0" r31="0" r32="0" r33="-1" x="0" y="0" z="-3000"/>
      <intrinsic centerPointU="20480" centerPointV="15360" focalLengthU="38400" focalLengthV="38400" radialDistortion1="-0.1" radialDistortion2="0.01" radialDistortion3="0" tangentalDistortion1="0.001" tangentalDistortion2="-0.002" skew="0"/>
    </camera>
    <camera active="0" serial="c2">
      <transform r11="1"/>
    </camera>
  </cameras>
</calibration>
"#;

    fn parse(text: &str) -> Result<Calibration, CalibError> {
        parse_qualisys(text, Path::new("c.qca.txt"))
    }

    #[test]
    fn reads_a_camera_in_opencv_conventions() {
        let calib = parse(ONE).unwrap();
        assert_eq!(calib.names(), ["c1"], "the inactive camera is left out");
        let cam = calib.camera_at(0);
        assert_eq!(cam.k()[(0, 0)], 600.0);
        assert_eq!(cam.k()[(0, 2)], 320.0);
        assert_eq!(cam.k()[(1, 2)], 240.0);
        assert_eq!(cam.distortion(), [-0.1, 0.01, 0.001, -0.002, 0.0]);
        assert_eq!(calib.image_size(0), Some((640, 480)));
        // R_q = diag(1, -1, -1) makes R the identity; the centre at z = -3 m.
        assert!((cam.rotation().matrix() - Matrix3::identity()).amax() < 1e-15);
        assert!((cam.centre().coords - Vector3::new(0.0, 0.0, -3.0)).norm() < 1e-12);
        // The world origin is 3 m in front of the camera, on its axis.
        let px = cam.project(&nalgebra::Point3::origin()).unwrap();
        assert!((px.x - 320.0).abs() < 1e-9 && (px.y - 240.0).abs() < 1e-9);
    }

    #[test]
    fn the_video_window_moves_the_principal_point() {
        let text = ONE.replace(
            r#"bottom="479" left="0" right="639" top="0""#,
            r#"bottom="489" left="20" right="659" top="10""#,
        );
        let calib = parse(&text).unwrap();
        assert_eq!(calib.camera_at(0).k()[(0, 2)], 300.0);
        assert_eq!(calib.camera_at(0).k()[(1, 2)], 230.0);
        assert_eq!(calib.image_size(0), Some((640, 480)));
    }

    #[test]
    fn sensor_extent_gives_the_size_without_fov_video() {
        let text = ONE
            .replace(
                r#"<fov_video bottom="479" left="0" right="639" top="0"/>"#,
                "",
            )
            .replace(
                r#"skew="0""#,
                r#"skew="0" sensorMaxU="40896" sensorMaxV="30656""#,
            );
        assert_eq!(parse(&text).unwrap().image_size(0), Some((640, 480)));
        let text = ONE.replace(
            r#"<fov_video bottom="479" left="0" right="639" top="0"/>"#,
            "",
        );
        assert_eq!(parse(&text).unwrap().image_size(0), None);
    }

    #[test]
    fn errors_name_file_line_camera_and_field() {
        let cases = [
            (
                ONE.replace(r#"focalLengthU="38400""#, r#"focalLengthU="38,400""#),
                "c.qca.txt:7: camera `c1`: `<intrinsic> focalLengthU`: `38,400` is not a number",
            ),
            (
                ONE.replace(r#"focalLengthU="38400""#, r#"focalLengthU="NaN""#),
                "`<intrinsic> focalLengthU`: `NaN` is not a finite number",
            ),
            (
                ONE.replace(r#"focalLengthU="38400""#, ""),
                "c.qca.txt:7: camera `c1`: `<intrinsic> focalLengthU`: missing attribute",
            ),
            (
                ONE.replace(r#"focalLengthU="38400""#, r#"focalLengthU="0""#),
                "must be positive",
            ),
            (
                ONE.replace(r#"r12="0""#, r#"r12="0.5""#),
                "c.qca.txt:6: camera `c1`: `<transform> r11`: r11 … r33 is not a rotation",
            ),
            (
                ONE.replace(r#"r11="1""#, r#"r11="-1""#),
                "is not a rotation matrix",
            ),
            (ONE.replace(r#"skew="0""#, r#"skew="2""#), "non-zero skew"),
            (
                ONE.replace(r#"serial="c1""#, ""),
                "c.qca.txt:4: camera `#1`: `<camera> serial`: missing attribute `serial`",
            ),
            (
                ONE.replace(r#"serial="c1""#, r#"serial="c 1""#),
                "`<camera> serial`: camera name `c 1`: use letters, digits",
            ),
            (
                ONE.replace(r#"active="0" serial="c2""#, r#"serial="c1""#),
                "camera name used twice (first at line 4)",
            ),
            (
                ONE.replace(r#"active="1""#, r#"active="yes""#),
                "`<camera> active`: `yes`",
            ),
            (
                ONE.replace(r#"right="639""#, r#"right="639.5""#),
                "not a whole number of pixels",
            ),
            (
                ONE.replace("<cameras>", "<cams>")
                    .replace("</cameras>", "</cams>"),
                "missing field `<cameras>`",
            ),
            (
                ONE.replace(r#"active="1""#, r#"active="0""#),
                "no active `<camera>`",
            ),
            (
                ONE.replace("<transform r11", "<transform <r11"),
                "c.qca.txt:6: not a Qualisys calibration (.qca.txt is XML)",
            ),
            ("<cal/>".to_string(), "the root element is `<cal>`"),
        ];
        for (text, want) in cases {
            let err = parse(&text).unwrap_err().to_string();
            assert!(err.contains(want), "{err}\n  does not contain\n{want}");
        }
        let text = ONE.replace(r#"<intrinsic centerPointU"#, r#"<intrinsix centerPointU"#);
        let err = parse(&text).unwrap_err().to_string();
        assert!(
            err.contains("`<intrinsic>`: missing: every camera needs its `<intrinsic>`"),
            "{err}"
        );
    }
}
