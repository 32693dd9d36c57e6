//! OpenPose's JSON keypoint files: one file per image, each person's body keypoints as
//! a flat list `pose_keypoints_2d = [x0, y0, c0, x1, y1, c1, …]`, pixels of the image the
//! detector saw (column, row; OpenCV's convention, in the distorted image), `c` the
//! detector's confidence in [0, 1]. A keypoint it did not find is written `0, 0, 0`.
//!
//! ```json
//! {"version": 1.3, "people": [{"person_id": [-1], "pose_keypoints_2d": [512.3, 230.1, 0.91, …]}]}
//! ```
//!
//! Files are named `<anything><frame number>[_keypoints].json` (OpenPose writes
//! `<video>_000000000012_keypoints.json`, Pose2Sim keeps `cam01.0012.json`): the frame
//! is the last run of digits of the name. The reader uses `serde_json`; what it checks
//! beyond the syntax is the format's own rules (three numbers per keypoint, the
//! layout's keypoint count, finite pixels, confidences in [0, 1]), each refusal naming
//! the file, the person and the keypoint.

use std::path::{Path, PathBuf};

use nalgebra::Point2;

use super::IoError;

/// Largest file accepted (bytes): a frame of a crowded scene is a few hundred kB.
pub const MAX_FILE_BYTES: u64 = 64 << 20;
/// Most people accepted in one file.
pub const MAX_PEOPLE: usize = 1000;

/// One keypoint the detector found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detected {
    /// Pixel (column, row), in the distorted image.
    pub pixel: Point2<f64>,
    /// Confidence in (0, 1].
    pub confidence: f64,
}

/// One person of a file: every keypoint of the layout, `None` where it was not found.
pub type Person = Vec<Option<Detected>>;

#[derive(serde::Deserialize)]
struct File {
    people: Vec<PersonEntry>,
}

#[derive(serde::Deserialize)]
struct PersonEntry {
    pose_keypoints_2d: Vec<f64>,
}

/// Reads an OpenPose file whose people have `keypoints` keypoints each (any count when
/// `None`, but the same for every person).
pub fn read_openpose(path: &Path, keypoints: Option<usize>) -> Result<Vec<Person>, IoError> {
    let meta = std::fs::metadata(path).map_err(|e| IoError::os(path, e))?;
    if meta.len() > MAX_FILE_BYTES {
        return Err(IoError::format(
            path,
            format!(
                "{} bytes: larger than an OpenPose keypoint file can be ({} MB at most)",
                meta.len(),
                MAX_FILE_BYTES >> 20
            ),
        ));
    }
    let text = std::fs::read_to_string(path).map_err(|e| IoError::os(path, e))?;
    parse_openpose(&text, path, keypoints)
}

/// Parses the text of an OpenPose file (see [`read_openpose`]); `path` names it in
/// errors.
pub fn parse_openpose(
    text: &str,
    path: &Path,
    keypoints: Option<usize>,
) -> Result<Vec<Person>, IoError> {
    let file: File = serde_json::from_str(text).map_err(|e| {
        // Python's json module writes NaN, which is not JSON.
        let hint = if text.contains("NaN") || text.contains("Infinity") {
            " (NaN or Infinity is not a JSON number: the detector wrote a value that is not a number)"
        } else {
            ""
        };
        IoError::format(
            path,
            format!(
                "not an OpenPose keypoint file: {e}{hint}; expected {{\"people\": [{{\"pose_keypoints_2d\": [x, y, confidence, …]}}]}}"
            ),
        )
    })?;
    if file.people.len() > MAX_PEOPLE {
        return Err(IoError::format(
            path,
            format!("{} people: more than {MAX_PEOPLE}", file.people.len()),
        ));
    }
    let mut expected = keypoints;
    let mut people = Vec::with_capacity(file.people.len());
    for (p, entry) in file.people.iter().enumerate() {
        let values = &entry.pose_keypoints_2d;
        if values.len() % 3 != 0 {
            return Err(IoError::format(
                path,
                format!(
                    "person {p}: pose_keypoints_2d has {} numbers, not three (x, y, confidence) per keypoint",
                    values.len()
                ),
            ));
        }
        let count = values.len() / 3;
        match expected {
            Some(n) if n != count => {
                return Err(IoError::format(
                    path,
                    format!(
                        "person {p}: {count} keypoints, but the keypoint layout has {n}{}",
                        if keypoints.is_some() {
                            " (is the layout in capture.json or the keypoint map the detector's?)"
                        } else {
                            " like the file's first person"
                        }
                    ),
                ));
            }
            _ => expected = Some(count),
        }
        let mut person = Vec::with_capacity(count);
        for (k, v) in values.chunks_exact(3).enumerate() {
            let (x, y, c) = (v[0], v[1], v[2]);
            if !(c.is_finite() && (0.0..=1.0 + 1e-6).contains(&c)) {
                return Err(IoError::format(
                    path,
                    format!("person {p}, keypoint {k}: confidence {c} is not in [0, 1]"),
                ));
            }
            if !(x.is_finite() && y.is_finite() && x.abs() < 1e6 && y.abs() < 1e6) {
                return Err(IoError::format(
                    path,
                    format!("person {p}, keypoint {k}: pixel ({x}, {y}) is not a pixel"),
                ));
            }
            person.push((c > 0.0).then(|| Detected {
                pixel: Point2::new(x, y),
                confidence: c.min(1.0),
            }));
        }
        people.push(person);
    }
    Ok(people)
}

/// The frame number of a keypoint file's name: the last run of digits of its stem
/// (without a trailing `_keypoints`).
pub fn frame_number(path: &Path) -> Option<u64> {
    let stem = path.file_stem()?.to_str()?;
    let stem = stem.strip_suffix("_keypoints").unwrap_or(stem);
    last_number(stem)
}

/// The last run of ASCII digits in `text`, as a number.
pub fn last_number(text: &str) -> Option<u64> {
    let end = text.rfind(|c: char| c.is_ascii_digit())? + 1;
    let start = text[..end]
        .rfind(|c: char| !c.is_ascii_digit())
        .map_or(0, |i| i + 1);
    text[start..end].parse().ok()
}

/// The keypoint files of a folder by frame number, sorted; two files of one frame
/// are refused.
pub fn list_files(dir: &Path) -> Result<Vec<(u64, PathBuf)>, IoError> {
    let mut out = Vec::new();
    let entries = std::fs::read_dir(dir).map_err(|e| IoError::os(dir, e))?;
    for entry in entries {
        let path = entry.map_err(|e| IoError::os(dir, e))?.path();
        if path.extension().and_then(|e| e.to_str()) != Some("json") {
            continue;
        }
        if let Some(n) = frame_number(&path) {
            out.push((n, path));
        }
    }
    out.sort();
    if let Some(w) = out.windows(2).find(|w| w[0].0 == w[1].0) {
        return Err(IoError::format(
            &w[1].1,
            format!(
                "frame {} has two keypoint files here (also {})",
                w[0].0,
                w[0].1.display()
            ),
        ));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_people_and_missing_keypoints() {
        let text = r#"{"version":1.3,"people":[{"person_id":[-1],"pose_keypoints_2d":[10,20,0.5, 0,0,0]},
            {"pose_keypoints_2d":[1,2,1, 3,4,0.25]}]}"#;
        let people = parse_openpose(text, Path::new("a.json"), Some(2)).unwrap();
        assert_eq!(people.len(), 2);
        assert_eq!(people[0][0].unwrap().pixel, Point2::new(10.0, 20.0));
        assert!(people[0][1].is_none());
        assert_eq!(people[1][1].unwrap().confidence, 0.25);
    }

    #[test]
    fn refuses_what_is_not_the_format() {
        let p = Path::new("cam01.0003.json");
        let wrong_count = r#"{"people":[{"pose_keypoints_2d":[1,2,1]}]}"#;
        let e = parse_openpose(wrong_count, p, Some(25))
            .unwrap_err()
            .to_string();
        assert!(e.contains("cam01.0003.json") && e.contains("1 keypoints") && e.contains("25"));
        let nan = r#"{"people":[{"pose_keypoints_2d":[1,2,NaN]}]}"#;
        let e = parse_openpose(nan, p, None).unwrap_err().to_string();
        assert!(e.contains("NaN"), "{e}");
        let bad_conf = r#"{"people":[{"pose_keypoints_2d":[1,2,3]}]}"#;
        assert!(parse_openpose(bad_conf, p, None).is_err());
        let ragged = r#"{"people":[{"pose_keypoints_2d":[1,2]}]}"#;
        assert!(parse_openpose(ragged, p, None).is_err());
        let mixed =
            r#"{"people":[{"pose_keypoints_2d":[1,2,1]},{"pose_keypoints_2d":[1,2,1,1,2,1]}]}"#;
        assert!(parse_openpose(mixed, p, None).is_err());
    }

    #[test]
    fn frame_numbers_from_names() {
        assert_eq!(frame_number(Path::new("cam01.0012.json")), Some(12));
        assert_eq!(
            frame_number(Path::new("vid_000000000034_keypoints.json")),
            Some(34)
        );
        assert_eq!(frame_number(Path::new("none.json")), None);
        assert_eq!(last_number("000099"), Some(99));
    }
}
