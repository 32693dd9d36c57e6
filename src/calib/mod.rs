//! Camera calibration files: the OpenCV FileStorage pair `intri.yml` + `extri.yml` of
//! EasyMocap / ZJU-MoCap (this module, read and written), Qualisys `.qca.txt`
//! ([`qualisys`]) and Pose2Sim `Calib*.toml` ([`pose2sim`]), both read only;
//! [`read_calibration_file`] picks the reader of a single file by its name. Every reader
//! returns a [`Calibration`] in OpenCV conventions (world → camera, metres, pixels;
//! see [`Camera`]), with the image size of each camera where the file states it.
//!
//! ## intri.yml and extri.yml
//!
//! `intri.yml` holds `names` (list of camera names) and, per camera `<c>`, `K_<c>` (3×3,
//! pixels) and `dist_<c>` (1×5 or 5×1, OpenCV order k1 k2 p1 p2 k3; fewer coefficients
//! are zero-padded). `extri.yml` holds `names` and, per camera, `Rot_<c>` (3×3 world →
//! camera rotation) and/or `R_<c>` (3×1 Rodrigues vector of the same rotation) and
//! `T_<c>` (3×1, metres): `Xc = Rot · X + T`. Both files start with `%YAML:1.0` and
//! store matrices as `!!opencv-matrix` maps `{rows, cols, dt, data: [...]}`.
//!
//! The reader is a hand-written parser of exactly this FileStorage subset (top-level
//! keys, matrices, string lists, scalars) rather than a general YAML crate: the subset
//! is small, OpenCV's `%YAML:1.0` directive and `!!opencv-matrix` tags need special
//! handling in general YAML parsers anyway, and the hand-written reader reports the file,
//! line and field of every problem. The writer emits the same layout with every number
//! in Rust's shortest round-trip form (`{:e}`), so read → write → read is exact and
//! `cv2.FileStorage` reads the output.
//!
//! ## Camera names across files
//!
//! Files name the same camera differently (`01` in EasyMocap, `cam01` or `cam_01` in
//! Pose2Sim, `int_cam01_img` after Pose2Sim's intrinsics folder). [`camera_key`]
//! reduces a name to a key that these spellings share, and [`Calibration::find`]
//! looks a name up exactly first, then by key, refusing a key two cameras share.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Rotation3, Vector3};

use crate::camera::{Camera, CameraError};
use crate::io::{IoError, write_atomic};

pub mod pose2sim;
pub mod qualisys;

pub use pose2sim::{parse_pose2sim, read_pose2sim};
pub use qualisys::{parse_qualisys, read_qualisys};

/// Largest disagreement (radians) tolerated between `Rot_<c>` and `R_<c>` when a file
/// has both.
const ROTATION_AGREEMENT: f64 = 1e-6;
/// Largest |RᵀR − I| entry for `Rot_<c>` to count as a rotation.
const ORTHONORMALITY: f64 = 1e-6;

/// A calibration file could not be read or is inconsistent; always names the file.
#[derive(Debug, thiserror::Error)]
pub enum CalibError {
    #[error(transparent)]
    Io(#[from] IoError),
    /// The text is not valid FileStorage YAML.
    #[error("{path}:{line}: {message}")]
    Syntax {
        path: PathBuf,
        line: usize,
        message: String,
    },
    /// A required field is absent.
    #[error("{path}: missing field `{field}`")]
    MissingField { path: PathBuf, field: String },
    /// A field has the wrong kind or shape.
    #[error("{path}: field `{field}`: {message}")]
    BadField {
        path: PathBuf,
        field: String,
        message: String,
    },
    /// A camera named in one file is absent from the other.
    #[error("{path}: camera `{camera}` is listed in {other} but not here")]
    MissingCamera {
        path: PathBuf,
        camera: String,
        other: PathBuf,
    },
    /// The values do not make a valid camera (singular K, NaN, …).
    #[error("{path}: field `{field}`: {source}")]
    Camera {
        path: PathBuf,
        field: String,
        #[source]
        source: Box<CameraError>,
    },
    /// A field of one camera is missing, malformed or not a valid value (Qualisys and
    /// Pose2Sim files: the line is the field's, or the camera's when it is missing).
    #[error("{path}:{line}: camera `{camera}`: `{field}`: {message}")]
    CameraField {
        path: PathBuf,
        line: usize,
        camera: String,
        field: String,
        message: String,
    },
    /// A file whose name says no calibration format softcap reads.
    #[error(
        "{path}: not a calibration format softcap reads: give a Qualisys `.qca.txt` (or `.qca`) or a Pose2Sim `.toml` file (an OpenCV intri.yml and extri.yml pair is read from a capture folder)"
    )]
    UnknownFormat { path: PathBuf },
}

/// One parsed FileStorage value.
#[derive(Debug, Clone, PartialEq)]
enum Node {
    Matrix {
        rows: usize,
        cols: usize,
        data: Vec<f64>,
    },
    List(Vec<String>),
    Scalar(String),
}

/// Intrinsics of one camera as stored in `intri.yml`.
#[derive(Debug, Clone, PartialEq)]
pub struct Intrinsics {
    pub k: Matrix3<f64>,
    /// k1 k2 p1 p2 k3.
    pub dist: [f64; 5],
}

/// Pose of one camera as stored in `extri.yml`: `Xc = rotation · X + translation`.
#[derive(Debug, Clone, PartialEq)]
pub struct Extrinsics {
    pub rotation: Rotation3<f64>,
    /// Metres.
    pub translation: Vector3<f64>,
}

/// A camera of a calibration, with its name (`"01"`, `cam_02`, …).
#[derive(Debug, Clone, PartialEq)]
pub struct NamedCamera {
    pub name: String,
    pub camera: Camera,
}

/// A set of named, calibrated cameras in file order (OpenCV conventions, metres; see
/// [`Camera`]), each with its image size when known. Names are unique.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    cameras: Vec<NamedCamera>,
    /// (width, height) in pixels per camera, when the file states it.
    image_sizes: Vec<Option<(u32, u32)>>,
}

impl Calibration {
    /// A calibration of `cameras`, in this order.
    ///
    /// # Panics
    /// When two cameras share a name (the readers refuse such files).
    pub fn new(cameras: Vec<NamedCamera>) -> Calibration {
        for (i, c) in cameras.iter().enumerate() {
            assert!(
                cameras[..i].iter().all(|o| o.name != c.name),
                "camera names are unique: `{}` twice",
                c.name
            );
        }
        let image_sizes = vec![None; cameras.len()];
        Calibration {
            cameras,
            image_sizes,
        }
    }

    /// The same cameras with these image sizes, (width, height) in pixels, one per
    /// camera in order (`None`: unknown).
    ///
    /// # Panics
    /// When `sizes` does not have one entry per camera.
    pub fn with_image_sizes(self, sizes: Vec<Option<(u32, u32)>>) -> Calibration {
        assert_eq!(sizes.len(), self.cameras.len(), "one image size per camera");
        Calibration {
            image_sizes: sizes,
            ..self
        }
    }

    /// The image size (width, height) in pixels of camera `i`, when the calibration file
    /// states it (Qualisys and Pose2Sim files do; `intri.yml` does not). `None` too when
    /// `i` is out of range.
    pub fn image_size(&self, i: usize) -> Option<(u32, u32)> {
        self.image_sizes.get(i).copied().flatten()
    }

    /// Number of cameras.
    pub fn len(&self) -> usize {
        self.cameras.len()
    }

    pub fn is_empty(&self) -> bool {
        self.cameras.is_empty()
    }

    /// The cameras with their names, in order.
    pub fn iter(&self) -> std::slice::Iter<'_, NamedCamera> {
        self.cameras.iter()
    }

    /// Every camera's name, in order.
    pub fn names(&self) -> Vec<String> {
        self.cameras.iter().map(|c| c.name.clone()).collect()
    }

    /// The name of camera `i`.
    ///
    /// # Panics
    /// When `i` is out of range.
    pub fn name(&self, i: usize) -> &str {
        &self.cameras[i].name
    }

    /// Every camera, in order.
    pub fn cameras(&self) -> impl ExactSizeIterator<Item = &Camera> + Clone {
        self.cameras.iter().map(|c| &c.camera)
    }

    /// Camera `i`.
    ///
    /// # Panics
    /// When `i` is out of range.
    pub fn camera_at(&self, i: usize) -> &Camera {
        &self.cameras[i].camera
    }

    /// The index of the camera called `name`.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.cameras.iter().position(|c| c.name == name)
    }

    /// The camera called `name`.
    pub fn camera(&self, name: &str) -> Option<&Camera> {
        self.index_of(name).map(|i| self.camera_at(i))
    }

    /// The index of the camera that `name` designates, as another file may spell it:
    /// the camera of exactly this name, else the only camera whose [`camera_key`] is
    /// `name`'s. `None` when no camera matches, or when two or more share the key
    /// (an ambiguous name is not guessed).
    pub fn find(&self, name: &str) -> Option<usize> {
        if let Some(i) = self.index_of(name) {
            return Some(i);
        }
        let key = camera_key(name);
        let mut matches = self
            .cameras
            .iter()
            .enumerate()
            .filter(|(_, c)| camera_key(&c.name) == key)
            .map(|(i, _)| i);
        match (matches.next(), matches.next()) {
            (Some(i), None) => Some(i),
            _ => None,
        }
    }
}

/// A camera name reduced to what its spellings in different files share, for
/// [`Calibration::find`]: lower case; a leading `int_` and a trailing `_img` (Pose2Sim's
/// intrinsics folders) removed; only letters and digits kept; a leading `camera` or
/// `cam` removed when a digit follows; the leading zeros of every run of digits
/// removed. So `cam01`, `cam_01`, `Cam1`, `cam-01`, `int_cam01_img`, `camera 1` and
/// `01` all have the key `1`, while `cam10` has `10` and `left` stays `left`.
pub fn camera_key(name: &str) -> String {
    let lower = name.trim().to_lowercase();
    let mut s = lower.as_str();
    if let Some(rest) = s.strip_prefix("int_") {
        s = rest;
    }
    if let Some(rest) = s.strip_suffix("_img") {
        s = rest;
    }
    let alnum: String = s.chars().filter(|c| c.is_alphanumeric()).collect();
    let mut s = alnum.as_str();
    for prefix in ["camera", "cam"] {
        if let Some(rest) = s.strip_prefix(prefix) {
            if rest.starts_with(|c: char| c.is_ascii_digit()) {
                s = rest;
                break;
            }
        }
    }
    let mut key = String::with_capacity(s.len());
    let mut chars = s.chars().peekable();
    let mut in_digits = false;
    while let Some(c) = chars.next() {
        if c.is_ascii_digit() {
            // A zero that starts a run of digits and is followed by another digit.
            let leading = !in_digits && c == '0';
            if leading && chars.peek().is_some_and(|n| n.is_ascii_digit()) {
                continue;
            }
            in_digits = true;
        } else {
            in_digits = false;
        }
        key.push(c);
    }
    key
}

/// Why `name` cannot name a camera read from a Qualisys or Pose2Sim file, if it cannot:
/// it becomes the camera's `images/<name>/` folder and its `K_<name>`, … keys of
/// `intri.yml` and `extri.yml`, whose keys OpenCV limits to letters, digits, `_`, `-`.
fn bad_camera_name(name: &str) -> Option<String> {
    if name.is_empty() {
        Some("an empty camera name".into())
    } else if !name
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
    {
        Some(format!(
            "camera name `{}`: use letters, digits, `_` and `-` only (the name becomes the camera's images/<camera>/ folder and its keys in intri.yml and extri.yml)",
            name.escape_debug()
        ))
    } else {
        None
    }
}

/// Reads the calibration in one file, by its name: `*.qca.txt` or `*.qca` is Qualisys
/// ([`read_qualisys`]), `*.toml` Pose2Sim ([`read_pose2sim`]); any other name is refused
/// with [`CalibError::UnknownFormat`].
pub fn read_calibration_file(path: &Path) -> Result<Calibration, CalibError> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_lowercase())
        .unwrap_or_default();
    if name.ends_with(".qca.txt") || name.ends_with(".qca") {
        read_qualisys(path)
    } else if name.ends_with(".toml") {
        read_pose2sim(path)
    } else {
        Err(CalibError::UnknownFormat {
            path: path.to_path_buf(),
        })
    }
}

fn unquote(s: &str) -> String {
    let s = s.trim();
    if s.len() >= 2
        && ((s.starts_with('"') && s.ends_with('"')) || (s.starts_with('\'') && s.ends_with('\'')))
    {
        s[1..s.len() - 1].to_string()
    } else {
        s.to_string()
    }
}

fn strip_comment(line: &str) -> &str {
    // `#` only starts a comment outside quotes; FileStorage never quotes a `#`.
    let mut in_quote = None;
    for (i, c) in line.char_indices() {
        match (c, in_quote) {
            ('"' | '\'', None) => in_quote = Some(c),
            (q, Some(open)) if q == open => in_quote = None,
            ('#', None) => return &line[..i],
            _ => {}
        }
    }
    line
}

/// Parses the FileStorage subset into top-level nodes (in a sorted map, so nothing
/// depends on hash order).
fn parse(path: &Path, text: &str) -> Result<BTreeMap<String, Node>, CalibError> {
    let syntax = |line: usize, message: String| CalibError::Syntax {
        path: path.to_path_buf(),
        line,
        message,
    };
    let lines: Vec<&str> = text.lines().collect();
    match lines.first().map(|l| l.trim()) {
        Some(first) if first.starts_with("%YAML") => {}
        _ => {
            return Err(syntax(
                1,
                "not an OpenCV FileStorage file: expected a `%YAML:1.0` header".into(),
            ));
        }
    }
    let mut nodes = BTreeMap::new();
    let mut i = 1;
    while i < lines.len() {
        let raw = strip_comment(lines[i]);
        let lineno = i + 1;
        i += 1;
        if raw.trim().is_empty() || raw.trim() == "---" || raw.trim() == "..." {
            continue;
        }
        if raw.starts_with(' ') || raw.starts_with('\t') {
            return Err(syntax(
                lineno,
                format!("unexpected indented line `{}`", raw.trim()),
            ));
        }
        let Some((key, rest)) = raw.split_once(':') else {
            return Err(syntax(
                lineno,
                format!("expected `key: value`, got `{}`", raw.trim()),
            ));
        };
        let key = unquote(key);
        let rest = rest.trim();
        // Gather the indented block that belongs to this key.
        let mut block: Vec<(usize, &str)> = Vec::new();
        while i < lines.len() {
            let l = strip_comment(lines[i]);
            if l.trim().is_empty() {
                i += 1;
                continue;
            }
            if !(l.starts_with(' ') || l.starts_with('\t') || l.starts_with('-')) {
                break;
            }
            block.push((i + 1, l.trim()));
            i += 1;
        }
        let node = if rest.starts_with("!!opencv-matrix")
            || (rest.is_empty() && block.first().is_some_and(|(_, l)| l.starts_with("rows")))
        {
            parse_matrix(path, &key, lineno, &block)?
        } else if rest.starts_with('[') {
            let mut all = rest.to_string();
            for (_, l) in &block {
                all.push(' ');
                all.push_str(l);
            }
            let inner = all
                .trim()
                .strip_prefix('[')
                .and_then(|s| s.strip_suffix(']'))
                .ok_or_else(|| syntax(lineno, format!("`{key}`: unterminated `[` list")))?;
            Node::List(
                inner
                    .split(',')
                    .map(unquote)
                    .filter(|s| !s.is_empty())
                    .collect(),
            )
        } else if rest.is_empty() {
            let mut items = Vec::new();
            for (ln, l) in &block {
                let Some(item) = l.strip_prefix('-') else {
                    return Err(syntax(
                        *ln,
                        format!("`{key}`: expected a `- item` line, got `{l}`"),
                    ));
                };
                items.push(unquote(item));
            }
            Node::List(items)
        } else {
            if let Some((ln, l)) = block.first() {
                return Err(syntax(
                    *ln,
                    format!("`{key}`: unexpected indented line `{l}`"),
                ));
            }
            Node::Scalar(unquote(rest))
        };
        if nodes.insert(key.clone(), node).is_some() {
            return Err(syntax(lineno, format!("field `{key}` appears twice")));
        }
    }
    Ok(nodes)
}

fn parse_matrix(
    path: &Path,
    key: &str,
    lineno: usize,
    block: &[(usize, &str)],
) -> Result<Node, CalibError> {
    let bad = |message: String| CalibError::BadField {
        path: path.to_path_buf(),
        field: key.to_string(),
        message,
    };
    let mut rows = None;
    let mut cols = None;
    let mut data_text: Option<String> = None;
    let mut j = 0;
    while j < block.len() {
        let (ln, l) = block[j];
        j += 1;
        let Some((k, v)) = l.split_once(':') else {
            return Err(CalibError::Syntax {
                path: path.to_path_buf(),
                line: ln,
                message: format!("`{key}`: expected `name: value`, got `{l}`"),
            });
        };
        let v = v.trim();
        match k.trim() {
            "rows" => {
                rows = Some(
                    v.parse::<usize>()
                        .map_err(|_| bad(format!("rows `{v}` is not a count")))?,
                )
            }
            "cols" => {
                cols = Some(
                    v.parse::<usize>()
                        .map_err(|_| bad(format!("cols `{v}` is not a count")))?,
                )
            }
            "dt" => {}
            "data" => {
                let mut text = v.to_string();
                while !text.contains(']') && j < block.len() {
                    text.push(' ');
                    text.push_str(block[j].1);
                    j += 1;
                }
                data_text = Some(text);
            }
            other => return Err(bad(format!("unknown matrix entry `{other}` (line {ln})"))),
        }
    }
    let rows = rows.ok_or_else(|| bad(format!("matrix without `rows` (line {lineno})")))?;
    let cols = cols.ok_or_else(|| bad(format!("matrix without `cols` (line {lineno})")))?;
    let text = data_text.ok_or_else(|| bad(format!("matrix without `data` (line {lineno})")))?;
    let inner = text
        .trim()
        .strip_prefix('[')
        .and_then(|s| s.strip_suffix(']'))
        .ok_or_else(|| bad("`data` is not a `[ … ]` list".into()))?;
    let mut data = Vec::new();
    for item in inner.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let v = match item {
            ".Nan" | ".nan" | ".NaN" => f64::NAN,
            ".Inf" | ".inf" | "+.Inf" => f64::INFINITY,
            "-.Inf" | "-.inf" => f64::NEG_INFINITY,
            _ => item
                .parse::<f64>()
                .map_err(|_| bad(format!("`{item}` is not a number")))?,
        };
        data.push(v);
    }
    if data.len() != rows * cols {
        return Err(bad(format!(
            "{rows}x{cols} matrix with {} values",
            data.len()
        )));
    }
    Ok(Node::Matrix { rows, cols, data })
}

fn names_of(path: &Path, nodes: &BTreeMap<String, Node>) -> Result<Vec<String>, CalibError> {
    match nodes.get("names") {
        Some(Node::List(names)) => Ok(names.clone()),
        Some(_) => Err(CalibError::BadField {
            path: path.to_path_buf(),
            field: "names".into(),
            message: "expected a list of camera names".into(),
        }),
        None => Err(CalibError::MissingField {
            path: path.to_path_buf(),
            field: "names".into(),
        }),
    }
}

/// The values of matrix `field`, which must have one of the `shapes` (rows, cols).
fn matrix<'a>(
    path: &Path,
    nodes: &'a BTreeMap<String, Node>,
    field: &str,
    shapes: &[(usize, usize)],
) -> Result<Option<&'a [f64]>, CalibError> {
    match nodes.get(field) {
        None => Ok(None),
        Some(Node::Matrix { rows, cols, data }) => {
            if !shapes.contains(&(*rows, *cols)) {
                return Err(CalibError::BadField {
                    path: path.to_path_buf(),
                    field: field.into(),
                    message: format!("expected a matrix of shape {shapes:?}, got {rows}x{cols}"),
                });
            }
            if let Some(v) = data.iter().find(|v| !v.is_finite()) {
                return Err(CalibError::BadField {
                    path: path.to_path_buf(),
                    field: field.into(),
                    message: format!("non-finite value {v}"),
                });
            }
            Ok(Some(data))
        }
        Some(_) => Err(CalibError::BadField {
            path: path.to_path_buf(),
            field: field.into(),
            message: "expected an !!opencv-matrix".into(),
        }),
    }
}

fn required<'a>(
    path: &Path,
    nodes: &'a BTreeMap<String, Node>,
    field: &str,
    shapes: &[(usize, usize)],
) -> Result<&'a [f64], CalibError> {
    matrix(path, nodes, field, shapes)?.ok_or_else(|| CalibError::MissingField {
        path: path.to_path_buf(),
        field: field.into(),
    })
}

/// Reads `intri.yml`: camera names in file order and their intrinsics.
pub fn read_intrinsics(path: &Path) -> Result<Vec<(String, Intrinsics)>, CalibError> {
    let text = std::fs::read_to_string(path).map_err(|e| IoError::os(path, e))?;
    parse_intrinsics(&text, path)
}

/// Parses the text of an `intri.yml` (see [`read_intrinsics`]); `path` names it in errors.
pub fn parse_intrinsics(text: &str, path: &Path) -> Result<Vec<(String, Intrinsics)>, CalibError> {
    let nodes = parse(path, text)?;
    let names = names_of(path, &nodes)?;
    let mut out = Vec::with_capacity(names.len());
    for name in names {
        let kf = format!("K_{name}");
        let k = Matrix3::from_row_slice(required(path, &nodes, &kf, &[(3, 3)])?);
        let df = format!("dist_{name}");
        let d = matrix(
            path,
            &nodes,
            &df,
            &[
                (1, 5),
                (5, 1),
                (1, 4),
                (4, 1),
                (1, 8),
                (8, 1),
                (1, 12),
                (12, 1),
                (1, 14),
                (14, 1),
            ],
        )?;
        let mut dist = [0.0; 5];
        if let Some(d) = d {
            if d.len() > 5 && d[5..].iter().any(|&v| v != 0.0) {
                return Err(CalibError::BadField {
                    path: path.to_path_buf(),
                    field: df,
                    message:
                        "rational / thin-prism / tilt coefficients beyond k3 are not supported"
                            .into(),
                });
            }
            for (slot, v) in dist.iter_mut().zip(d) {
                *slot = *v;
            }
        }
        // Validate K here so the error names this file and field.
        Camera::new(k, dist, Rotation3::identity(), Vector3::zeros()).map_err(|source| {
            CalibError::Camera {
                path: path.to_path_buf(),
                field: kf.clone(),
                source: Box::new(source),
            }
        })?;
        out.push((name, Intrinsics { k, dist }));
    }
    Ok(out)
}

/// Reads `extri.yml`: camera names and their world → camera rotation and translation.
pub fn read_extrinsics(path: &Path) -> Result<Vec<(String, Extrinsics)>, CalibError> {
    let text = std::fs::read_to_string(path).map_err(|e| IoError::os(path, e))?;
    parse_extrinsics(&text, path)
}

/// Parses the text of an `extri.yml` (see [`read_extrinsics`]); `path` names it in errors.
pub fn parse_extrinsics(text: &str, path: &Path) -> Result<Vec<(String, Extrinsics)>, CalibError> {
    let nodes = parse(path, text)?;
    let names = names_of(path, &nodes)?;
    let mut out = Vec::with_capacity(names.len());
    for name in names {
        let bad = |field: &str, message: String| CalibError::BadField {
            path: path.to_path_buf(),
            field: field.into(),
            message,
        };
        let rot_f = format!("Rot_{name}");
        let rod_f = format!("R_{name}");
        let rot = matrix(path, &nodes, &rot_f, &[(3, 3)])?;
        let rod = matrix(path, &nodes, &rod_f, &[(3, 1), (1, 3)])?;
        let rotation = match (rot, rod) {
            (Some(m), rod) => {
                let m = Matrix3::from_row_slice(m);
                let err = (m.transpose() * m - Matrix3::identity()).amax();
                if err > ORTHONORMALITY || m.determinant() < 0.0 {
                    return Err(bad(
                        &rot_f,
                        format!(
                            "not a rotation matrix (|RᵀR − I| = {err:e}, det = {})",
                            m.determinant()
                        ),
                    ));
                }
                let r = Rotation3::from_matrix_unchecked(m);
                if let Some(v) = rod {
                    let r2 = Rotation3::from_scaled_axis(Vector3::new(v[0], v[1], v[2]));
                    let angle = r.angle_to(&r2);
                    if angle > ROTATION_AGREEMENT {
                        return Err(bad(
                            &rod_f,
                            format!("disagrees with `{rot_f}` by {angle:e} rad"),
                        ));
                    }
                }
                r
            }
            (None, Some(v)) => Rotation3::from_scaled_axis(Vector3::new(v[0], v[1], v[2])),
            (None, None) => {
                return Err(CalibError::MissingField {
                    path: path.to_path_buf(),
                    field: format!("{rot_f}` or `{rod_f}"),
                });
            }
        };
        let t = required(path, &nodes, &format!("T_{name}"), &[(3, 1), (1, 3)])?;
        out.push((
            name,
            Extrinsics {
                rotation,
                translation: Vector3::new(t[0], t[1], t[2]),
            },
        ));
    }
    Ok(out)
}

/// Reads a camera set from `intri.yml` and `extri.yml`; the names of `intri.yml` give
/// the order, and every camera must be in both files.
pub fn read_calibration(intri: &Path, extri: &Path) -> Result<Calibration, CalibError> {
    let intrinsics = read_intrinsics(intri)?;
    let extrinsics = read_extrinsics(extri)?;
    for (name, _) in &extrinsics {
        if !intrinsics.iter().any(|(n, _)| n == name) {
            return Err(CalibError::MissingCamera {
                path: intri.to_path_buf(),
                camera: name.clone(),
                other: extri.to_path_buf(),
            });
        }
    }
    let mut cameras = Vec::new();
    for (name, intr) in intrinsics {
        let Some((_, pose)) = extrinsics.iter().find(|(n, _)| *n == name) else {
            return Err(CalibError::MissingCamera {
                path: extri.to_path_buf(),
                camera: name,
                other: intri.to_path_buf(),
            });
        };
        let camera =
            Camera::new(intr.k, intr.dist, pose.rotation, pose.translation).map_err(|source| {
                CalibError::Camera {
                    path: extri.to_path_buf(),
                    field: format!("Rot_{name}"),
                    source: Box::new(source),
                }
            })?;
        if cameras.iter().any(|c: &NamedCamera| c.name == name) {
            return Err(CalibError::BadField {
                path: intri.to_path_buf(),
                field: "names".into(),
                message: format!("camera `{name}` is listed twice"),
            });
        }
        cameras.push(NamedCamera { name, camera });
    }
    Ok(Calibration::new(cameras))
}

fn push_matrix(out: &mut String, key: &str, rows: usize, cols: usize, data: &[f64]) {
    let _ = writeln!(
        out,
        "{key}: !!opencv-matrix\n   rows: {rows}\n   cols: {cols}\n   dt: d"
    );
    let values: Vec<String> = data.iter().map(|v| format!("{v:e}")).collect();
    let _ = writeln!(out, "   data: [ {} ]", values.join(", "));
}

fn push_names(out: &mut String, names: &[String]) {
    out.push_str("%YAML:1.0\n---\nnames:\n");
    for n in names {
        let _ = writeln!(out, "   - \"{n}\"");
    }
}

/// The text of `intri.yml` for a camera set.
pub fn intrinsics_text(calib: &Calibration) -> String {
    let mut out = String::new();
    push_names(&mut out, &calib.names());
    for NamedCamera { name, camera: cam } in calib.iter() {
        let k: Vec<f64> = cam.k().transpose().iter().copied().collect();
        push_matrix(&mut out, &format!("K_{name}"), 3, 3, &k);
        push_matrix(&mut out, &format!("dist_{name}"), 1, 5, &cam.distortion());
    }
    out
}

/// The text of `extri.yml` for a camera set (both `R_` Rodrigues and `Rot_`).
pub fn extrinsics_text(calib: &Calibration) -> String {
    let mut out = String::new();
    push_names(&mut out, &calib.names());
    for NamedCamera { name, camera: cam } in calib.iter() {
        let rod = cam.rotation().scaled_axis();
        push_matrix(&mut out, &format!("R_{name}"), 3, 1, rod.as_slice());
        let rot: Vec<f64> = cam
            .rotation()
            .matrix()
            .transpose()
            .iter()
            .copied()
            .collect();
        push_matrix(&mut out, &format!("Rot_{name}"), 3, 3, &rot);
        push_matrix(
            &mut out,
            &format!("T_{name}"),
            3,
            1,
            cam.translation().as_slice(),
        );
    }
    out
}

/// Writes `intri.yml` and `extri.yml` atomically.
pub fn write_calibration(
    intri: &Path,
    extri: &Path,
    calib: &Calibration,
) -> Result<(), CalibError> {
    let text = intrinsics_text(calib);
    write_atomic(intri, |out| out.write_all(text.as_bytes()))?;
    let text = extrinsics_text(calib);
    write_atomic(extri, |out| out.write_all(text.as_bytes()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_multiline_data_and_quoted_names() {
        let text = "%YAML:1.0\n---\nnames:\n   - \"01\"\nK_01: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 1., 0., 2.,\n       0., 1., 3., 0., 0., 1. ]\n";
        let nodes = parse(Path::new("x.yml"), text).unwrap();
        assert_eq!(nodes["names"], Node::List(vec!["01".into()]));
        match &nodes["K_01"] {
            Node::Matrix { rows, cols, data } => {
                assert_eq!((*rows, *cols), (3, 3));
                assert_eq!(data, &[1., 0., 2., 0., 1., 3., 0., 0., 1.]);
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn syntax_error_names_line() {
        let text = "%YAML:1.0\n---\nK_01: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 1., 0., oops ]\n";
        let err = parse(Path::new("intri.yml"), text).unwrap_err().to_string();
        assert!(
            err.contains("intri.yml") && err.contains("K_01") && err.contains("oops"),
            "{err}"
        );
    }

    #[test]
    fn camera_keys_match_the_spellings_of_one_camera() {
        for name in [
            "cam01",
            "cam_01",
            "Cam1",
            "cam-01",
            "CAM 1",
            "int_cam01_img",
            "01",
            "1",
            "camera_001",
        ] {
            assert_eq!(camera_key(name), "1", "{name}");
        }
        assert_eq!(camera_key("cam10"), "10");
        assert_eq!(camera_key("cam00"), "0");
        assert_eq!(camera_key("left"), "left");
        assert_eq!(camera_key("cam_left"), "camleft");
        assert_eq!(camera_key("cam"), "cam");
        assert_eq!(camera_key("C02_b007"), "c2b7");
        assert_eq!(camera_key(""), "");
    }

    fn named(names: &[&str]) -> Calibration {
        let cam =
            Camera::pinhole(500.0, 320.0, 240.0, Rotation3::identity(), Vector3::zeros()).unwrap();
        Calibration::new(
            names
                .iter()
                .map(|n| NamedCamera {
                    name: n.to_string(),
                    camera: cam.clone(),
                })
                .collect(),
        )
    }

    #[test]
    fn find_matches_exactly_then_by_key_and_refuses_ambiguity() {
        let calib = named(&["01", "02", "cam10"]);
        assert_eq!(calib.find("02"), Some(1));
        assert_eq!(calib.find("cam_02"), Some(1));
        assert_eq!(calib.find("int_cam01_img"), Some(0));
        assert_eq!(calib.find("Cam10"), Some(2));
        assert_eq!(calib.find("cam03"), None);
        // Two cameras of one key: only the exact names find them.
        let calib = named(&["cam1", "cam_01"]);
        assert_eq!(calib.find("cam1"), Some(0));
        assert_eq!(calib.find("cam_01"), Some(1));
        assert_eq!(calib.find("01"), None);
    }

    #[test]
    fn image_sizes_are_none_unless_given() {
        let calib = named(&["a", "b"]);
        assert_eq!(calib.image_size(0), None);
        let calib = calib.with_image_sizes(vec![Some((640, 480)), None]);
        assert_eq!(calib.image_size(0), Some((640, 480)));
        assert_eq!(calib.image_size(1), None);
        assert_eq!(calib.image_size(2), None);
    }

    #[test]
    fn calibration_files_are_read_by_their_names() {
        let err = read_calibration_file(Path::new("calib.json")).unwrap_err();
        assert!(matches!(err, CalibError::UnknownFormat { .. }), "{err}");
        assert!(err.to_string().contains(".qca.txt"), "{err}");
        // Known names go to their reader (here: the file does not exist).
        for name in ["x.qca.txt", "X.QCA", "Calib.toml"] {
            let err = read_calibration_file(Path::new(name)).unwrap_err();
            assert!(matches!(err, CalibError::Io(_)), "{name}: {err}");
        }
    }

    #[test]
    fn camera_names_must_be_folder_names_and_opencv_keys() {
        assert_eq!(bad_camera_name("cam_01-b"), None);
        for name in ["", "a b", "a/b", "../x", "a:b", "a\"b", "ç"] {
            assert!(bad_camera_name(name).is_some(), "{name}");
        }
    }
}
