//! PLY point clouds and triangle meshes (world frame, metres).
//!
//! Reading accepts every PLY flavour (ASCII, binary little/big endian, any scalar type)
//! through `ply-rs-bw`; writing emits binary little-endian PLY directly, which is a
//! dozen lines and avoids building a property map per vertex.

use std::path::Path;

use nalgebra::Point3;
use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{DefaultElement, Ply, Property};

use super::{IoError, write_atomic};
use crate::mesh::TriMesh;

fn scalar(p: &Property) -> Option<f64> {
    Some(match *p {
        Property::Char(v) => v.into(),
        Property::UChar(v) => v.into(),
        Property::Short(v) => v.into(),
        Property::UShort(v) => v.into(),
        Property::Int(v) => v.into(),
        Property::UInt(v) => v.into(),
        Property::Float(v) => v.into(),
        Property::Double(v) => v,
        _ => return None,
    })
}

fn read_bytes(path: &Path) -> Result<Vec<u8>, IoError> {
    std::fs::read(path).map_err(|e| IoError::os(path, e))
}

fn parse_elements(
    bytes: &[u8],
    path: &Path,
) -> Result<ply_rs_bw::ply::Ply<DefaultElement>, IoError> {
    let unreadable =
        |e: ply_rs_bw::parser::ParseError| IoError::format(path, parse_failure(&e.to_string()));
    let parser = Parser::<DefaultElement>::new();
    let mut reader = Reader::new(bytes);
    let header = parser.read_header(&mut reader).map_err(unreadable)?;
    // An entry without properties takes no bytes, so a binary file could declare any
    // number of them and the reader would collect them until memory runs out.
    if let Some(e) = header
        .elements
        .values()
        .find(|e| e.count > 0 && e.properties.is_empty())
    {
        return Err(IoError::format(
            path,
            format!(
                "PLY element `{}` declares {} entries but no properties",
                e.name, e.count
            ),
        ));
    }
    let payload = parser
        .read_payload(&mut reader, &header)
        .map_err(unreadable)?;
    // Data beyond the declared elements means the header's counts are wrong: reading
    // only what it declares would silently drop the rest. (A line end or two after the
    // data is what some writers add: not data.)
    if reader.get_ref().iter().any(|b| !b.is_ascii_whitespace()) {
        let declared: Vec<String> = header
            .elements
            .iter()
            .map(|(name, e)| format!("{} `{name}`", e.count))
            .collect();
        return Err(IoError::format(
            path,
            format!(
                "more data follows the {} element(s) the header declares: the header's element counts are wrong (or the file is two files joined)",
                declared.join(" and ")
            ),
        ));
    }
    let mut ply = Ply::new();
    ply.header = header;
    ply.payload = payload;
    Ok(ply)
}

/// A sentence for the PLY parser's error (which quotes its grammar).
fn parse_failure(message: &str) -> String {
    let line = message
        .strip_prefix("Line ")
        .and_then(|rest| rest.split(':').next())
        .and_then(|n| n.trim().parse::<usize>().ok());
    let quoted = message
        .split("String: '")
        .nth(1)
        .and_then(|rest| rest.split('\'').next())
        .map(str::trim);
    match (line, quoted) {
        (Some(line), Some(text)) => format!(
            "line {line}: `{text}` is not a list of numbers of the types the header declares (PLY has no `nan` or `inf`; write finite numbers)"
        ),
        (Some(line), None) => format!(
            "line {line}: not readable as PLY ({})",
            message.lines().next().unwrap_or(message)
        ),
        _ => format!(
            "not a readable PLY file: {}",
            message.lines().next().unwrap_or(message)
        ),
    }
}

fn vertices_of(
    path: &Path,
    ply: &ply_rs_bw::ply::Ply<DefaultElement>,
) -> Result<Vec<Point3<f64>>, IoError> {
    let Some(elements) = ply.payload.get("vertex") else {
        return Err(IoError::format(path, "no `vertex` element"));
    };
    let mut out = Vec::with_capacity(elements.len());
    for (i, e) in elements.iter().enumerate() {
        let mut xyz = [0.0; 3];
        for (k, name) in ["x", "y", "z"].iter().enumerate() {
            xyz[k] = e.get(*name).and_then(scalar).ok_or_else(|| {
                IoError::format(path, format!("vertex {i} has no numeric `{name}`"))
            })?;
        }
        out.push(Point3::new(xyz[0], xyz[1], xyz[2]));
    }
    Ok(out)
}

/// Reads the vertices of a PLY file as a point cloud. Non-finite points are kept; the
/// caller decides (observations reject them with a count).
pub fn read_points(path: &Path) -> Result<Vec<Point3<f64>>, IoError> {
    parse_points(&read_bytes(path)?, path)
}

/// Parses the bytes of a PLY file as a point cloud (see [`read_points`]); `path` names
/// it in errors.
pub fn parse_points(bytes: &[u8], path: &Path) -> Result<Vec<Point3<f64>>, IoError> {
    let ply = parse_elements(bytes, path)?;
    vertices_of(path, &ply)
}

/// Reads a PLY triangle mesh (polygons are fanned into triangles).
pub fn read_mesh(path: &Path) -> Result<TriMesh, IoError> {
    parse_mesh(&read_bytes(path)?, path)
}

/// Parses the bytes of a PLY triangle mesh (see [`read_mesh`]); `path` names it in
/// errors.
pub fn parse_mesh(bytes: &[u8], path: &Path) -> Result<TriMesh, IoError> {
    let ply = parse_elements(bytes, path)?;
    let vertices = vertices_of(path, &ply)?;
    let mut triangles = Vec::new();
    if let Some(faces) = ply.payload.get("face") {
        for (i, f) in faces.iter().enumerate() {
            let list = f
                .get("vertex_indices")
                .or_else(|| f.get("vertex_index"))
                .and_then(|p| p.to_u32_list())
                .ok_or_else(|| {
                    IoError::format(path, format!("face {i} has no vertex index list"))
                })?;
            if let Some(&bad) = list.iter().find(|&&v| v as usize >= vertices.len()) {
                return Err(IoError::format(
                    path,
                    format!(
                        "face {i} refers to vertex {bad}, but there are {}",
                        vertices.len()
                    ),
                ));
            }
            for k in 1..list.len().saturating_sub(1) {
                triangles.push([list[0], list[k], list[k + 1]]);
            }
        }
    }
    Ok(TriMesh {
        vertices,
        triangles,
        labels: None,
    })
}

/// Writes a point cloud as binary PLY (double coordinates).
pub fn write_points(path: &Path, points: &[Point3<f64>]) -> Result<(), IoError> {
    write_atomic(path, |out| {
        write!(
            out,
            "ply\nformat binary_little_endian 1.0\ncomment softcap point cloud, metres\n\
             element vertex {}\nproperty double x\nproperty double y\nproperty double z\nend_header\n",
            points.len()
        )?;
        for p in points {
            for c in p.coords.iter() {
                out.write_all(&c.to_le_bytes())?;
            }
        }
        Ok(())
    })
}

/// Writes a triangle mesh as binary PLY; labels, when present, become a `uint segment`
/// vertex property.
pub fn write_mesh(path: &Path, mesh: &TriMesh) -> Result<(), IoError> {
    write_atomic(path, |out| {
        write!(
            out,
            "ply\nformat binary_little_endian 1.0\ncomment softcap mesh, metres\n\
             element vertex {}\nproperty float x\nproperty float y\nproperty float z\n",
            mesh.vertices.len()
        )?;
        if mesh.labels.is_some() {
            writeln!(out, "property uint segment")?;
        }
        write!(
            out,
            "element face {}\nproperty list uchar uint vertex_indices\nend_header\n",
            mesh.triangles.len()
        )?;
        for (i, p) in mesh.vertices.iter().enumerate() {
            for c in p.coords.iter() {
                out.write_all(&(*c as f32).to_le_bytes())?;
            }
            if let Some(labels) = &mesh.labels {
                out.write_all(&labels.get(i).copied().unwrap_or(0).to_le_bytes())?;
            }
        }
        for t in &mesh.triangles {
            out.write_all(&[3u8])?;
            for v in t {
                out.write_all(&v.to_le_bytes())?;
            }
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mesh_round_trip_keeps_vertices_and_faces() {
        let dir = std::env::temp_dir().join(format!("softcap-ply-{}", std::process::id()));
        let path = dir.join("tet.ply");
        let mesh = TriMesh {
            vertices: vec![
                Point3::new(0.0, 0.0, 0.0),
                Point3::new(1.0, 0.0, 0.0),
                Point3::new(0.0, 1.0, 0.0),
                Point3::new(0.0, 0.0, 1.0),
            ],
            triangles: vec![[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]],
            labels: Some(vec![0, 1, 2, 3]),
        };
        write_mesh(&path, &mesh).unwrap();
        let back = read_mesh(&path).unwrap();
        assert_eq!(back.triangles, mesh.triangles);
        assert_eq!(back.vertices, mesh.vertices);
        write_points(&path, &mesh.vertices).unwrap();
        assert_eq!(read_points(&path).unwrap(), mesh.vertices);
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn garbage_is_an_error_naming_the_file() {
        let dir = std::env::temp_dir().join(format!("softcap-ply-bad-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("bad.ply");
        std::fs::write(&path, b"not a ply at all").unwrap();
        let err = read_points(&path).unwrap_err().to_string();
        assert!(err.contains("bad.ply"), "{err}");
        std::fs::remove_dir_all(dir).unwrap();
    }
}
