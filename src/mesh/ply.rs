//! PLY reading (ASCII, binary little- and big-endian): the `vertex` element's `x y z` and the `face` element's
//! index lists, polygons fanned into triangles; every other element and property is skipped. Enough for meshes
//! made by external reconstruction tools (NKSR, Open3D, MeshLab), which `map.json` may point to.

use glam::Vec3;

#[derive(Clone, Copy, Debug, PartialEq)]
enum Format {
    Ascii,
    BinaryLittle,
    BinaryBig,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(name: &str) -> Option<Scalar> {
        Some(match name {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }
}

#[derive(Clone, Debug)]
enum Property {
    Scalar(String, Scalar),
    /// `property list <count type> <item type> name`.
    List(String, Scalar, Scalar),
}

#[derive(Clone, Debug)]
struct Element {
    name: String,
    count: usize,
    properties: Vec<Property>,
}

/// Reads values one at a time from the body, in the file's format.
struct Body<'a> {
    format: Format,
    bytes: &'a [u8],
    pos: usize,
}

impl Body<'_> {
    fn value(&mut self, t: Scalar) -> Result<f64, String> {
        if self.format == Format::Ascii {
            while self.pos < self.bytes.len() && self.bytes[self.pos].is_ascii_whitespace() {
                self.pos += 1;
            }
            let start = self.pos;
            while self.pos < self.bytes.len() && !self.bytes[self.pos].is_ascii_whitespace() {
                self.pos += 1;
            }
            if start == self.pos {
                return Err("the file ends before all elements were read (truncated?)".into());
            }
            let word = std::str::from_utf8(&self.bytes[start..self.pos]).map_err(|_| "non-text data in ASCII PLY")?;
            return word.parse::<f64>().map_err(|_| format!("`{word}` is not a number"));
        }
        let n = t.size();
        let Some(b) = self.bytes.get(self.pos..self.pos + n) else {
            return Err("the file ends before all elements were read (truncated?)".into());
        };
        self.pos += n;
        let mut a = [0u8; 8];
        a[..n].copy_from_slice(b);
        if self.format == Format::BinaryBig {
            a[..n].reverse();
        }
        Ok(match t {
            Scalar::I8 => a[0] as i8 as f64,
            Scalar::U8 => a[0] as f64,
            Scalar::I16 => i16::from_le_bytes([a[0], a[1]]) as f64,
            Scalar::U16 => u16::from_le_bytes([a[0], a[1]]) as f64,
            Scalar::I32 => i32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f64,
            Scalar::U32 => u32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f64,
            Scalar::F32 => f32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f64,
            Scalar::F64 => f64::from_le_bytes(a),
        })
    }
}

/// Parses a PLY file's bytes into vertices and triangles (not yet validated). Errors say what is wrong.
pub fn parse(bytes: &[u8]) -> Result<(Vec<Vec3>, Vec<[u32; 3]>), String> {
    let end = find(bytes, b"end_header").ok_or("not a PLY file: no `end_header` line")?;
    let header = std::str::from_utf8(&bytes[..end]).map_err(|_| "the PLY header is not text")?;
    let mut lines = header.lines().map(str::trim).filter(|l| !l.is_empty());
    if lines.next() != Some("ply") {
        return Err("not a PLY file: it does not start with `ply`".into());
    }
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    for line in lines {
        let w: Vec<&str> = line.split_whitespace().collect();
        match w.as_slice() {
            ["format", f, _version] => {
                format = Some(match *f {
                    "ascii" => Format::Ascii,
                    "binary_little_endian" => Format::BinaryLittle,
                    "binary_big_endian" => Format::BinaryBig,
                    other => return Err(format!("unknown PLY format `{other}`")),
                })
            }
            ["comment", ..] | ["obj_info", ..] => {}
            ["element", name, count] => elements.push(Element {
                name: name.to_string(),
                count: count.parse().map_err(|_| format!("element `{name}` has a bad count `{count}`"))?,
                properties: Vec::new(),
            }),
            ["property", "list", ct, it, name] => {
                let (Some(ct), Some(it)) = (Scalar::parse(ct), Scalar::parse(it)) else {
                    return Err(format!("property list `{name}` has an unknown type"));
                };
                let e = elements.last_mut().ok_or("a property comes before any element")?;
                e.properties.push(Property::List(name.to_string(), ct, it));
            }
            ["property", t, name] => {
                let t = Scalar::parse(t).ok_or_else(|| format!("property `{name}` has an unknown type `{t}`"))?;
                let e = elements.last_mut().ok_or("a property comes before any element")?;
                e.properties.push(Property::Scalar(name.to_string(), t));
            }
            _ => return Err(format!("unreadable PLY header line `{line}`")),
        }
    }
    let format = format.ok_or("the PLY header has no `format` line")?;
    // The body starts after the newline that ends `end_header`.
    let mut start = end + b"end_header".len();
    while start < bytes.len() && bytes[start] != b'\n' {
        start += 1;
    }
    let mut body = Body { format, bytes, pos: (start + 1).min(bytes.len()) };
    let (mut vertices, mut triangles) = (Vec::new(), Vec::new());
    for e in &elements {
        let xyz: Vec<Option<usize>> = ["x", "y", "z"]
            .iter()
            .map(|n| e.properties.iter().position(|p| matches!(p, Property::Scalar(m, _) if m == n)))
            .collect();
        if e.name == "vertex" && xyz.iter().any(Option::is_none) {
            return Err("the vertex element lacks x, y or z".into());
        }
        if e.properties.is_empty() {
            continue; // nothing to read, whatever the count says
        }
        let mut scalars = vec![0f64; e.properties.len()];
        for k in 0..e.count {
            for (j, p) in e.properties.iter().enumerate() {
                match p {
                    Property::Scalar(_, t) => scalars[j] = body.value(*t)?,
                    Property::List(name, ct, it) => {
                        let n = body.value(*ct)?;
                        if !(0.0..=1e6).contains(&n) {
                            return Err(format!("{} {k}: list `{name}` has a bad length {n}", e.name));
                        }
                        let items = (0..n as usize).map(|_| body.value(*it)).collect::<Result<Vec<_>, _>>()?;
                        let is_face = e.name == "face" && (name == "vertex_indices" || name == "vertex_index");
                        if is_face {
                            if let Some(bad) = items.iter().find(|i| **i < 0.0 || i.fract() != 0.0) {
                                return Err(format!("face {k} has a bad vertex index {bad}"));
                            }
                            // Fan the polygon into triangles.
                            for w in 1..items.len().saturating_sub(1) {
                                triangles.push([items[0] as u32, items[w] as u32, items[w + 1] as u32]);
                            }
                        }
                    }
                }
            }
            if e.name == "vertex" {
                let c = |i: usize| scalars[xyz[i].unwrap_or(0)] as f32;
                vertices.push(Vec3::new(c(0), c(1), c(2)));
            }
        }
    }
    Ok((vertices, triangles))
}

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}

#[cfg(test)]
mod tests {
    use super::*;

    const QUAD: &str = "ply\nformat ascii 1.0\ncomment made by hand\nelement vertex 4\nproperty float x\n\
                        property float y\nproperty float z\nproperty uchar red\nelement face 1\n\
                        property list uchar int vertex_indices\nend_header\n0 0 0 255\n1 0 0 0\n1 1 0 0\n0 1 0 0\n\
                        4 0 1 2 3\n";

    fn binary(little: bool) -> Vec<u8> {
        let order = if little { "binary_little_endian" } else { "binary_big_endian" };
        let mut b = format!(
            "ply\nformat {order} 1.0\nelement vertex 3\nproperty double x\nproperty double y\nproperty double z\n\
             element face 1\nproperty list uchar uint vertex_index\nend_header\n"
        )
        .into_bytes();
        let put = |b: &mut Vec<u8>, x: &[u8]| {
            let mut x = x.to_vec();
            if !little {
                x.reverse();
            }
            b.extend(x);
        };
        for v in [[0.0f64, 0.0, 5.0], [2.0, 0.0, 5.0], [0.0, 3.0, 5.0]] {
            for c in v {
                put(&mut b, &c.to_le_bytes());
            }
        }
        b.push(3);
        for i in [0u32, 1, 2] {
            put(&mut b, &i.to_le_bytes());
        }
        b
    }

    #[test]
    fn ascii_polygons_are_fanned() {
        let (v, t) = parse(QUAD.as_bytes()).unwrap();
        assert_eq!(v.len(), 4);
        assert_eq!(v[2], Vec3::new(1.0, 1.0, 0.0));
        assert_eq!(t, vec![[0, 1, 2], [0, 2, 3]]);
    }

    #[test]
    fn binary_both_byte_orders() {
        for little in [true, false] {
            let (v, t) = parse(&binary(little)).unwrap();
            assert_eq!(v, vec![Vec3::new(0.0, 0.0, 5.0), Vec3::new(2.0, 0.0, 5.0), Vec3::new(0.0, 3.0, 5.0)]);
            assert_eq!(t, vec![[0, 1, 2]]);
        }
    }

    #[test]
    fn bad_files_say_what_is_wrong() {
        let b = binary(true);
        let e = parse(&b[..b.len() - 3]).unwrap_err();
        assert!(e.contains("truncated"), "{e}");
        assert!(parse(b"solid stl").unwrap_err().contains("end_header"));
        assert!(parse(b"plx\nend_header\n").unwrap_err().contains("start with `ply`"));
        let no_z = QUAD.replace("property float z\n", "");
        assert!(parse(no_z.as_bytes()).unwrap_err().contains("x, y or z"));
        let words = QUAD.replace("1 1 0 0", "1 one 0 0");
        assert!(parse(words.as_bytes()).unwrap_err().contains("`one` is not a number"));
        // An element without properties and an absurd count is skipped, not looped over.
        let empty = QUAD.replace("element face 1", "element junk 18446744073709551615\nelement face 1");
        assert_eq!(parse(empty.as_bytes()).unwrap().1.len(), 2);
    }
}
