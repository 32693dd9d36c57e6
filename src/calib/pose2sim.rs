//! Pose2Sim calibration files (`Calib*.toml`).
//!
//! One table per camera, in file order, in OpenCV conventions:
//!
//! ```toml
//! [int_cam01_img]
//! name = "int_cam01_img"              # optional; else the table's key names the camera
//! size = [ 1088.0, 1920.0]            # image width, height (pixels)
//! matrix = [ [ 1671.5, 0.0, 564.6], [ 0.0, 1671.4, 933.0], [ 0.0, 0.0, 1.0]]  # K
//! distortions = [ -0.053, 0.151, -0.0001, 0.00065]   # k1 k2 p1 p2 (k3 optional)
//! rotation = [ 1.6788, 1.0320, -0.3910]     # Rodrigues vector, world → camera
//! translation = [ 0.2609, 0.9642, 2.9330]   # metres, Xc = R·X + t
//! fisheye = false                     # optional; true is refused
//!
//! [metadata]                          # not a camera
//! adjusted = false
//! error = 0.0
//! ```
//!
//! The tables `metadata`, `capture_volume`, `charuco` and `checkerboard` are not
//! cameras and are skipped, as are top-level keys that are not tables; every other
//! table is a camera and must have `matrix`, `distortions`, `rotation` and
//! `translation`. `size` is optional (the image size is then unknown). A fisheye camera
//! (`fisheye = true`, OpenCV's equidistant model) is refused: softcap's cameras are
//! pinhole cameras with OpenCV's 5-coefficient distortion.
//!
//! Values are read as they are. TOML files that Pose2Sim converted from a Qualisys
//! `.qca.txt` may hold distortions divided by 64 by mistake (k1 ≈ −0.0007 for a lens
//! whose checkerboard calibration gives −0.05); when the `.qca.txt` is at hand, read it
//! instead (see [`super::qualisys`]).
//!
//! The TOML is parsed with the `toml` crate's spanned document tree (so every error
//! names its line); the camera layout above is checked here, field by field.

use std::ops::Range;
use std::path::Path;

use nalgebra::{Matrix3, Rotation3, Vector3};
use toml::Spanned;
use toml::de::{DeTable, DeValue};

use super::{CalibError, Calibration, NamedCamera};
use crate::camera::{Camera, CameraError};
use crate::io::IoError;

/// Tables of a Pose2Sim calibration that are not cameras.
const NOT_CAMERAS: [&str; 4] = ["metadata", "capture_volume", "charuco", "checkerboard"];
/// Largest image side accepted, pixels.
const MAX_IMAGE_SIDE: f64 = 1_000_000.0;

/// Reads a Pose2Sim `Calib*.toml` calibration (see the [module](self) docs).
pub fn read_pose2sim(path: &Path) -> Result<Calibration, CalibError> {
    let text = std::fs::read_to_string(path).map_err(|e| IoError::os(path, e))?;
    parse_pose2sim(&text, path)
}

/// Parses the text of a Pose2Sim calibration (see [`read_pose2sim`]); `path` names it
/// in errors.
pub fn parse_pose2sim(text: &str, path: &Path) -> Result<Calibration, CalibError> {
    // A byte-order mark is not TOML; editors on Windows may write one.
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let line = |pos: usize| {
        let pos = pos.min(text.len());
        text.as_bytes()[..pos]
            .iter()
            .filter(|&&b| b == b'\n')
            .count()
            + 1
    };
    let doc = DeTable::parse(text).map_err(|e| CalibError::Syntax {
        path: path.to_path_buf(),
        line: e.span().map_or(1, |s| line(s.start)),
        message: format!("not a valid TOML calibration: {}", e.message()),
    })?;
    // The map is sorted by key; the cameras keep the file's order.
    let mut tables: Vec<(&Spanned<_>, &DeTable)> = doc
        .get_ref()
        .iter()
        .filter_map(|(k, v)| v.get_ref().as_table().map(|t| (k, t)))
        .filter(|(k, _)| !NOT_CAMERAS.contains(&k.get_ref().as_ref()))
        .collect();
    tables.sort_by_key(|(k, _)| k.span().start);
    let mut cameras: Vec<NamedCamera> = Vec::new();
    let mut sizes = Vec::new();
    let mut lines: Vec<usize> = Vec::new();
    for (key, table) in tables {
        let mut ctx = Ctx {
            path,
            line: &line,
            camera: key.get_ref().to_string(),
            section: key.span(),
        };
        let (name, name_at) = match table.get("name") {
            Some(v) => match v.get_ref().as_str() {
                Some(s) => (s.to_string(), v.span()),
                None => return Err(ctx.bad(v, "name", "expected the camera's name as a string")),
            },
            None => (ctx.camera.clone(), key.span()),
        };
        if let Some(message) = super::bad_camera_name(&name) {
            return Err(CalibError::CameraField {
                path: path.to_path_buf(),
                line: line(name_at.start),
                camera: ctx.camera.clone(),
                field: "name".into(),
                message,
            });
        }
        ctx.camera = name.clone();
        if let Some(i) = cameras.iter().position(|c| c.name == name) {
            return Err(ctx.bad(
                key,
                "name",
                &format!("camera name used twice (first at line {})", lines[i]),
            ));
        }
        if let Some(v) = table.get("fisheye") {
            match v.get_ref().as_bool() {
                Some(false) => {}
                Some(true) => {
                    return Err(ctx.bad(
                        v,
                        "fisheye",
                        "fisheye lenses are not supported: softcap's cameras are pinhole cameras with OpenCV's k1 k2 p1 p2 k3 distortion",
                    ));
                }
                None => return Err(ctx.bad(v, "fisheye", "expected true or false")),
            }
        }
        let (k, k_at) = ctx.matrix(table)?;
        let d = ctx.numbers(table, "distortions", &[4, 5])?;
        let mut dist = [0.0; 5];
        dist[..d.len()].copy_from_slice(&d);
        let r_at = ctx.field(table, "rotation")?;
        let r = ctx.numbers(table, "rotation", &[3])?;
        let t = ctx.numbers(table, "translation", &[3])?;
        let rotation = Rotation3::from_scaled_axis(Vector3::new(r[0], r[1], r[2]));
        let size = match table.get("size") {
            None => None,
            Some(v) => {
                let s = ctx.numbers(table, "size", &[2])?;
                let whole = |v: f64| (1.0..=MAX_IMAGE_SIDE).contains(&v) && v.fract() == 0.0;
                if !(whole(s[0]) && whole(s[1])) {
                    return Err(ctx.bad(
                        v,
                        "size",
                        &format!(
                            "[{}, {}]: expected the image's width and height, whole numbers of pixels",
                            s[0], s[1]
                        ),
                    ));
                }
                Some((s[0] as u32, s[1] as u32))
            }
        };
        let camera = Camera::new(k, dist, rotation, Vector3::new(t[0], t[1], t[2])).map_err(
            |e| match e {
                CameraError::SingularK { .. } => ctx.bad(k_at, "matrix", &e.to_string()),
                // Finite values all; a Rodrigues vector too long to normalise.
                _ => ctx.bad(r_at, "rotation", &e.to_string()),
            },
        )?;
        lines.push(line(key.span().start));
        cameras.push(NamedCamera { name, camera });
        sizes.push(size);
    }
    if cameras.is_empty() {
        return Err(CalibError::BadField {
            path: path.to_path_buf(),
            field: "[<camera>]".into(),
            message: "no camera tables: a Pose2Sim calibration has one table per camera, with `matrix`, `distortions`, `rotation` and `translation`".into(),
        });
    }
    Ok(Calibration::new(cameras).with_image_sizes(sizes))
}

/// The file, section and camera errors name.
struct Ctx<'a> {
    path: &'a Path,
    line: &'a dyn Fn(usize) -> usize,
    camera: String,
    section: Range<usize>,
}

impl Ctx<'_> {
    fn bad<T>(&self, at: &Spanned<T>, field: &str, message: &str) -> CalibError {
        CalibError::CameraField {
            path: self.path.to_path_buf(),
            line: (self.line)(at.span().start),
            camera: self.camera.clone(),
            field: field.into(),
            message: message.into(),
        }
    }

    fn field<'t, 'i>(
        &self,
        table: &'t DeTable<'i>,
        field: &str,
    ) -> Result<&'t Spanned<DeValue<'i>>, CalibError> {
        table.get(field).ok_or_else(|| CalibError::CameraField {
            path: self.path.to_path_buf(),
            line: (self.line)(self.section.start),
            camera: self.camera.clone(),
            field: field.into(),
            message: "missing".into(),
        })
    }

    /// The finite numbers of array `field`, of one of the lengths `lens`.
    fn numbers(
        &self,
        table: &DeTable,
        field: &str,
        lens: &[usize],
    ) -> Result<Vec<f64>, CalibError> {
        let v = self.field(table, field)?;
        let expected = || {
            let lens: Vec<String> = lens.iter().map(|n| n.to_string()).collect();
            format!("expected an array of {} numbers", lens.join(" or "))
        };
        let Some(items) = v.get_ref().as_array() else {
            return Err(self.bad(v, field, &expected()));
        };
        if !lens.contains(&items.len()) {
            return Err(self.bad(
                v,
                field,
                &format!("{}, got {} values", expected(), items.len()),
            ));
        }
        items.iter().map(|item| self.number(item, field)).collect()
    }

    fn number(&self, item: &Spanned<DeValue>, field: &str) -> Result<f64, CalibError> {
        let value = match item.get_ref() {
            DeValue::Float(f) => f.as_str().parse::<f64>().ok(),
            DeValue::Integer(i) => i64::from_str_radix(i.as_str(), i.radix())
                .ok()
                .map(|i| i as f64),
            _ => None,
        };
        match value {
            Some(v) if v.is_finite() => Ok(v),
            Some(v) => Err(self.bad(item, field, &format!("{v} is not a finite number"))),
            None => Err(self.bad(
                item,
                field,
                &format!("expected a number, got a {}", item.get_ref().type_str()),
            )),
        }
    }

    /// `matrix`: K as 3 rows of 3 numbers, and where it is.
    fn matrix<'t, 'i>(
        &self,
        table: &'t DeTable<'i>,
    ) -> Result<(Matrix3<f64>, &'t Spanned<DeValue<'i>>), CalibError> {
        let v = self.field(table, "matrix")?;
        let shape = |got: String| {
            format!(
                "expected K as 3 rows of 3 numbers, [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]; got {got}"
            )
        };
        let rows = match v.get_ref().as_array() {
            Some(rows) if rows.len() == 3 => rows,
            Some(rows) => {
                return Err(self.bad(v, "matrix", &shape(format!("{} rows", rows.len()))));
            }
            None => {
                return Err(self.bad(v, "matrix", &shape(format!("a {}", v.get_ref().type_str()))));
            }
        };
        let mut k = Matrix3::zeros();
        for (i, row) in rows.iter().enumerate() {
            let items = match row.get_ref().as_array() {
                Some(items) if items.len() == 3 => items,
                Some(items) => {
                    let got = format!("{} values in row {}", items.len(), i + 1);
                    return Err(self.bad(row, "matrix", &shape(got)));
                }
                None => {
                    let got = format!("a {} as row {}", row.get_ref().type_str(), i + 1);
                    return Err(self.bad(row, "matrix", &shape(got)));
                }
            };
            for (j, item) in items.iter().enumerate() {
                k[(i, j)] = self.number(item, "matrix")?;
            }
        }
        Ok((k, v))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TWO: &str = "[b]\nname = \"cam_02\"\nsize = [ 640.0, 480.0]\nmatrix = [ [ 600.0, 0.0, 320.0], [ 0.0, 600.0, 240.0], [ 0.0, 0.0, 1.0]]\ndistortions = [ -0.1, 0.01, 0.001, -0.002]\nrotation = [ 0.0, 0.0, 0.0]\ntranslation = [ 0.0, 0.0, 3.0]\nfisheye = false\n\n[a]\nmatrix = [ [ 700, 0, 320], [ 0, 700, 240], [ 0, 0, 1]]\ndistortions = [ 0.0, 0.0, 0.0, 0.0, 0.5]\nrotation = [ 0.0, 0.1, 0.0]\ntranslation = [ 0.5, 0.0, 3.0]\n\n[metadata]\nadjusted = false\nerror = 0.0\n";

    fn parse(text: &str) -> Result<Calibration, CalibError> {
        parse_pose2sim(text, Path::new("Calib.toml"))
    }

    #[test]
    fn reads_cameras_in_file_order_skipping_metadata() {
        let calib = parse(TWO).unwrap();
        assert_eq!(calib.names(), ["cam_02", "a"]);
        assert_eq!(calib.image_size(0), Some((640, 480)));
        assert_eq!(calib.image_size(1), None);
        let b = calib.camera_at(0);
        assert_eq!(b.distortion(), [-0.1, 0.01, 0.001, -0.002, 0.0]);
        assert_eq!(b.translation(), &Vector3::new(0.0, 0.0, 3.0));
        let a = calib.camera_at(1);
        assert_eq!(a.k()[(0, 0)], 700.0, "integers are numbers too");
        assert_eq!(a.distortion()[4], 0.5);
        assert!((a.rotation().angle() - 0.1).abs() < 1e-15);
    }

    #[test]
    fn errors_name_file_line_camera_and_field() {
        let cases = [
            (
                TWO.replace(", [ 0.0, 0.0, 1.0]]", "]"),
                "Calib.toml:4: camera `cam_02`: `matrix`: expected K as 3 rows of 3 numbers, [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]; got 2 rows",
            ),
            (
                TWO.replace("[ 0.0, 600.0, 240.0]", "[ 0.0, 600.0]"),
                "Calib.toml:4: camera `cam_02`: `matrix`: expected K as 3 rows of 3 numbers, [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]; got 2 values in row 2",
            ),
            (
                TWO.replace("600.0, 0.0, 320.0", "0.0, 0.0, 320.0"),
                "Calib.toml:4: camera `cam_02`: `matrix`: intrinsic matrix K is singular",
            ),
            (
                TWO.replace("fisheye = false", "fisheye = true"),
                "Calib.toml:8: camera `cam_02`: `fisheye`: fisheye lenses are not supported",
            ),
            (
                TWO.replace("fisheye = false", "fisheye = 1"),
                "`fisheye`: expected true or false",
            ),
            (
                TWO.replace("[ -0.1, 0.01, 0.001, -0.002]", "[ -0.1, 0.01]"),
                "Calib.toml:5: camera `cam_02`: `distortions`: expected an array of 4 or 5 numbers, got 2 values",
            ),
            (
                TWO.replace("rotation = [ 0.0, 0.1, 0.0]", "rotation = [ nan, 0.1, 0.0]"),
                "Calib.toml:13: camera `a`: `rotation`: NaN is not a finite number",
            ),
            (
                TWO.replace(
                    "rotation = [ 0.0, 0.1, 0.0]",
                    "rotation = [ \"x\", 0.1, 0.0]",
                ),
                "`rotation`: expected a number, got a string",
            ),
            (
                TWO.replace("translation = [ 0.5, 0.0, 3.0]\n", ""),
                "Calib.toml:10: camera `a`: `translation`: missing",
            ),
            (
                TWO.replace("[ 640.0, 480.0]", "[ 640.5, 480.0]"),
                "`size`: [640.5, 480]: expected the image's width and height",
            ),
            (
                TWO.replace("[ 640.0, 480.0]", "640"),
                "`size`: expected an array of 2 numbers",
            ),
            (
                TWO.replace("[a]", "[a]\nname = \"cam_02\""),
                "Calib.toml:10: camera `cam_02`: `name`: camera name used twice (first at line 1)",
            ),
            (
                TWO.replace("name = \"cam_02\"", "name = \"cam 02\""),
                "Calib.toml:2: camera `b`: `name`: camera name `cam 02`: use letters, digits",
            ),
            (
                TWO.replace("[a]", "[\"a.b\"]"),
                "Calib.toml:10: camera `a.b`: `name`: camera name `a.b`: use letters",
            ),
            (
                TWO.replace("name = \"cam_02\"", "name = 2"),
                "`name`: expected the camera's name as a string",
            ),
            (
                TWO.replace("[ 640.0, 480.0]", "[ 640.0, 480.0"),
                "Calib.toml:4: not a valid TOML calibration: missing comma",
            ),
            ("[metadata]\nerror = 0.0\n".to_string(), "no camera tables"),
        ];
        for (text, want) in cases {
            let err = parse(&text).unwrap_err().to_string();
            assert!(err.contains(want), "{err}\n  does not contain\n{want}");
        }
    }
}
