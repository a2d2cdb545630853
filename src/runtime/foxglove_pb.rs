//! Protobuf encodings of the two Foxglove schemas the recording and the live view carry as
//! binary: `foxglove.CompressedImage` (camera frames, floor masks) and `foxglove.PointCloud`
//! (the sonar echoes), with the schema data Foxglove wants for a protobuf channel (a
//! serialized `google.protobuf.FileDescriptorSet`).
//!
//! Why protobuf: in JSON a JPEG's bytes travel base64-encoded, 4/3 of their size; in
//! protobuf they are one length-delimited field, a few bytes over the JPEG. The handful of
//! wire types needed here (varint, 64-bit double, 32-bit fixed, length-delimited) are
//! written by hand in a few lines, as the protobuf encoding guide lays them out, instead of
//! bringing in a code generator; field numbers and types follow the Foxglove schema
//! reference, and the tests read what is written back by field number.

/// The protobuf wire types used here.
const WIRE_VARINT: u64 = 0;
const WIRE_I64: u64 = 1;
const WIRE_LEN: u64 = 2;
const WIRE_I32: u64 = 5;

fn varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn key(out: &mut Vec<u8>, field: u32, wire: u64) {
    varint(out, (u64::from(field) << 3) | wire);
}

fn varint_field(out: &mut Vec<u8>, field: u32, v: u64) {
    key(out, field, WIRE_VARINT);
    varint(out, v);
}

fn double_field(out: &mut Vec<u8>, field: u32, v: f64) {
    key(out, field, WIRE_I64);
    out.extend_from_slice(&v.to_le_bytes());
}

fn fixed32_field(out: &mut Vec<u8>, field: u32, v: u32) {
    key(out, field, WIRE_I32);
    out.extend_from_slice(&v.to_le_bytes());
}

fn bytes_field(out: &mut Vec<u8>, field: u32, v: &[u8]) {
    key(out, field, WIRE_LEN);
    varint(out, v.len() as u64);
    out.extend_from_slice(v);
}

fn string_field(out: &mut Vec<u8>, field: u32, v: &str) {
    bytes_field(out, field, v.as_bytes());
}

/// A nested message in field `field`, written by `body` after a one-byte length that is
/// widened in place when the body turns out to need more (never for the small timestamps
/// and poses, so nothing moves then).
fn message_field(out: &mut Vec<u8>, field: u32, body: impl FnOnce(&mut Vec<u8>)) {
    key(out, field, WIRE_LEN);
    let at = out.len();
    out.push(0);
    body(out);
    let len = out.len() - at - 1;
    if len < 0x80 {
        out[at] = len as u8;
    } else {
        let mut prefix = Vec::with_capacity(10);
        varint(&mut prefix, len as u64);
        out.splice(at..at + 1, prefix);
    }
}

/// A `google.protobuf.Timestamp` of `ns` nanoseconds since the Unix epoch.
fn timestamp_field(out: &mut Vec<u8>, field: u32, ns: u64) {
    message_field(out, field, |m| {
        varint_field(m, 1, ns / 1_000_000_000);
        varint_field(m, 2, ns % 1_000_000_000);
    });
}

/// Appends a `foxglove.CompressedImage` (timestamp 1, data 2, format 3, frame_id 4) to `out`.
pub fn compressed_image(
    out: &mut Vec<u8>,
    stamp_ns: u64,
    frame_id: &str,
    format: &str,
    data: &[u8],
) {
    timestamp_field(out, 1, stamp_ns);
    bytes_field(out, 2, data);
    string_field(out, 3, format);
    string_field(out, 4, frame_id);
}

/// `foxglove.PackedElementField.NumericType.FLOAT32`.
const FLOAT32: u64 = 7;

/// The per-point fields of [`point_cloud_xyz_range`]: four float32 at these offsets.
pub const POINT_FIELDS: [&str; 4] = ["x", "y", "z", "range_m"];
/// Bytes a point.
pub const POINT_STRIDE: u32 = 16;

/// Appends a `foxglove.PointCloud` (timestamp 1, frame_id 2, pose 3, point_stride 4,
/// fields 5, data 6) of `points` (x, y, z in metres in `frame_id`, and the range the point
/// was measured at) with the identity pose to `out`.
pub fn point_cloud_xyz_range(
    out: &mut Vec<u8>,
    stamp_ns: u64,
    frame_id: &str,
    points: impl ExactSizeIterator<Item = [f32; 4]>,
) {
    timestamp_field(out, 1, stamp_ns);
    string_field(out, 2, frame_id);
    message_field(out, 3, |pose| {
        message_field(pose, 1, |p| {
            for (k, v) in [0.0, 0.0, 0.0].into_iter().enumerate() {
                double_field(p, k as u32 + 1, v);
            }
        });
        message_field(pose, 2, |q| {
            for (k, v) in [0.0, 0.0, 0.0, 1.0].into_iter().enumerate() {
                double_field(q, k as u32 + 1, v);
            }
        });
    });
    fixed32_field(out, 4, POINT_STRIDE);
    for (k, name) in POINT_FIELDS.iter().enumerate() {
        message_field(out, 5, |f| {
            string_field(f, 1, name);
            fixed32_field(f, 2, 4 * k as u32);
            varint_field(f, 3, FLOAT32);
        });
    }
    key(out, 6, WIRE_LEN);
    varint(out, points.len() as u64 * u64::from(POINT_STRIDE));
    for p in points {
        for v in p {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
}

// ---- Schemas: FileDescriptorSets, built from a table of the messages ----

/// `google.protobuf.FieldDescriptorProto.Type`.
#[derive(Clone, Copy)]
enum Kind {
    Double = 1,
    Int64 = 3,
    Int32 = 5,
    Fixed32 = 7,
    String = 9,
    Message = 11,
    Bytes = 12,
    Enum = 14,
}

struct FieldDef {
    name: &'static str,
    number: u32,
    kind: Kind,
    /// The full name (`.package.Type`) of a message or enum field.
    type_name: &'static str,
    repeated: bool,
}

const fn field(name: &'static str, number: u32, kind: Kind) -> FieldDef {
    FieldDef {
        name,
        number,
        kind,
        type_name: "",
        repeated: false,
    }
}

const fn typed(name: &'static str, number: u32, kind: Kind, type_name: &'static str) -> FieldDef {
    FieldDef {
        name,
        number,
        kind,
        type_name,
        repeated: false,
    }
}

struct EnumDef {
    name: &'static str,
    values: &'static [(&'static str, i32)],
}

struct MessageDef {
    name: &'static str,
    fields: &'static [FieldDef],
    enums: &'static [EnumDef],
}

struct FileDef {
    name: &'static str,
    package: &'static str,
    dependencies: &'static [&'static str],
    messages: &'static [MessageDef],
}

const TIMESTAMP_FILE: FileDef = FileDef {
    name: "google/protobuf/timestamp.proto",
    package: "google.protobuf",
    dependencies: &[],
    messages: &[MessageDef {
        name: "Timestamp",
        fields: &[
            field("seconds", 1, Kind::Int64),
            field("nanos", 2, Kind::Int32),
        ],
        enums: &[],
    }],
};

const COMPRESSED_IMAGE_FILE: FileDef = FileDef {
    name: "foxglove/CompressedImage.proto",
    package: "foxglove",
    dependencies: &["google/protobuf/timestamp.proto"],
    messages: &[MessageDef {
        name: "CompressedImage",
        fields: &[
            typed("timestamp", 1, Kind::Message, ".google.protobuf.Timestamp"),
            field("frame_id", 4, Kind::String),
            field("data", 2, Kind::Bytes),
            field("format", 3, Kind::String),
        ],
        enums: &[],
    }],
};

const VECTOR3_FILE: FileDef = FileDef {
    name: "foxglove/Vector3.proto",
    package: "foxglove",
    dependencies: &[],
    messages: &[MessageDef {
        name: "Vector3",
        fields: &[
            field("x", 1, Kind::Double),
            field("y", 2, Kind::Double),
            field("z", 3, Kind::Double),
        ],
        enums: &[],
    }],
};

const QUATERNION_FILE: FileDef = FileDef {
    name: "foxglove/Quaternion.proto",
    package: "foxglove",
    dependencies: &[],
    messages: &[MessageDef {
        name: "Quaternion",
        fields: &[
            field("x", 1, Kind::Double),
            field("y", 2, Kind::Double),
            field("z", 3, Kind::Double),
            field("w", 4, Kind::Double),
        ],
        enums: &[],
    }],
};

const POSE_FILE: FileDef = FileDef {
    name: "foxglove/Pose.proto",
    package: "foxglove",
    dependencies: &["foxglove/Quaternion.proto", "foxglove/Vector3.proto"],
    messages: &[MessageDef {
        name: "Pose",
        fields: &[
            typed("position", 1, Kind::Message, ".foxglove.Vector3"),
            typed("orientation", 2, Kind::Message, ".foxglove.Quaternion"),
        ],
        enums: &[],
    }],
};

const PACKED_ELEMENT_FIELD_FILE: FileDef = FileDef {
    name: "foxglove/PackedElementField.proto",
    package: "foxglove",
    dependencies: &[],
    messages: &[MessageDef {
        name: "PackedElementField",
        fields: &[
            field("name", 1, Kind::String),
            field("offset", 2, Kind::Fixed32),
            typed(
                "type",
                3,
                Kind::Enum,
                ".foxglove.PackedElementField.NumericType",
            ),
        ],
        enums: &[EnumDef {
            name: "NumericType",
            values: &[
                ("UNKNOWN", 0),
                ("UINT8", 1),
                ("INT8", 2),
                ("UINT16", 3),
                ("INT16", 4),
                ("UINT32", 5),
                ("INT32", 6),
                ("FLOAT32", 7),
                ("FLOAT64", 8),
            ],
        }],
    }],
};

const POINT_CLOUD_FILE: FileDef = FileDef {
    name: "foxglove/PointCloud.proto",
    package: "foxglove",
    dependencies: &[
        "foxglove/PackedElementField.proto",
        "foxglove/Pose.proto",
        "google/protobuf/timestamp.proto",
    ],
    messages: &[MessageDef {
        name: "PointCloud",
        fields: &[
            typed("timestamp", 1, Kind::Message, ".google.protobuf.Timestamp"),
            field("frame_id", 2, Kind::String),
            typed("pose", 3, Kind::Message, ".foxglove.Pose"),
            field("point_stride", 4, Kind::Fixed32),
            FieldDef {
                repeated: true,
                ..typed("fields", 5, Kind::Message, ".foxglove.PackedElementField")
            },
            field("data", 6, Kind::Bytes),
        ],
        enums: &[],
    }],
};

/// A `google.protobuf.FileDescriptorSet` (file 1) of `files`, dependencies first.
fn descriptor_set(files: &[&FileDef]) -> Vec<u8> {
    let mut out = Vec::with_capacity(1024);
    for f in files {
        message_field(&mut out, 1, |file| {
            string_field(file, 1, f.name);
            string_field(file, 2, f.package);
            for d in f.dependencies {
                string_field(file, 3, d);
            }
            for m in f.messages {
                message_field(file, 4, |msg| {
                    string_field(msg, 1, m.name);
                    for fd in m.fields {
                        message_field(msg, 2, |fp| {
                            string_field(fp, 1, fd.name);
                            varint_field(fp, 3, u64::from(fd.number));
                            // LABEL_OPTIONAL = 1, LABEL_REPEATED = 3.
                            varint_field(fp, 4, if fd.repeated { 3 } else { 1 });
                            varint_field(fp, 5, fd.kind as u64);
                            if !fd.type_name.is_empty() {
                                string_field(fp, 6, fd.type_name);
                            }
                            string_field(fp, 10, &json_name(fd.name));
                        });
                    }
                    for e in m.enums {
                        message_field(msg, 4, |ep| {
                            string_field(ep, 1, e.name);
                            for (name, number) in e.values {
                                message_field(ep, 2, |vp| {
                                    string_field(vp, 1, name);
                                    varint_field(vp, 2, *number as u64);
                                });
                            }
                        });
                    }
                });
            }
            string_field(file, 12, "proto3");
        });
    }
    out
}

/// protoc's JSON name of a field: snake_case to lowerCamelCase.
fn json_name(name: &str) -> String {
    let mut out = String::with_capacity(name.len());
    let mut upper = false;
    for c in name.chars() {
        if c == '_' {
            upper = true;
        } else if upper {
            out.push(c.to_ascii_uppercase());
            upper = false;
        } else {
            out.push(c);
        }
    }
    out
}

/// Schema name and data of `foxglove.CompressedImage`.
pub fn compressed_image_schema() -> (&'static str, Vec<u8>) {
    (
        "foxglove.CompressedImage",
        descriptor_set(&[&TIMESTAMP_FILE, &COMPRESSED_IMAGE_FILE]),
    )
}

/// Schema name and data of `foxglove.PointCloud`.
pub fn point_cloud_schema() -> (&'static str, Vec<u8>) {
    (
        "foxglove.PointCloud",
        descriptor_set(&[
            &TIMESTAMP_FILE,
            &VECTOR3_FILE,
            &QUATERNION_FILE,
            &POSE_FILE,
            &PACKED_ELEMENT_FIELD_FILE,
            &POINT_CLOUD_FILE,
        ]),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One field of a protobuf message: (number, wire type, varint value or the bytes).
    #[derive(Debug, PartialEq)]
    enum Value<'a> {
        Varint(u64),
        Fixed64([u8; 8]),
        Fixed32([u8; 4]),
        Len(&'a [u8]),
    }

    /// Splits a message into its fields, by the wire format (independent of the writer).
    fn fields(mut b: &[u8]) -> Vec<(u32, Value<'_>)> {
        fn read_varint(b: &mut &[u8]) -> u64 {
            let mut v = 0u64;
            let mut shift = 0;
            loop {
                let byte = b[0];
                *b = &b[1..];
                v |= u64::from(byte & 0x7F) << shift;
                if byte & 0x80 == 0 {
                    return v;
                }
                shift += 7;
            }
        }
        let mut out = Vec::new();
        while !b.is_empty() {
            let k = read_varint(&mut b);
            let value = match k & 7 {
                0 => Value::Varint(read_varint(&mut b)),
                1 => {
                    let v = b[..8].try_into().unwrap();
                    b = &b[8..];
                    Value::Fixed64(v)
                }
                5 => {
                    let v = b[..4].try_into().unwrap();
                    b = &b[4..];
                    Value::Fixed32(v)
                }
                2 => {
                    let n = read_varint(&mut b) as usize;
                    let v = &b[..n];
                    b = &b[n..];
                    Value::Len(v)
                }
                w => panic!("wire type {w}"),
            };
            out.push(((k >> 3) as u32, value));
        }
        out
    }

    fn len_of<'a>(f: &[(u32, Value<'a>)], n: u32) -> Vec<&'a [u8]> {
        f.iter()
            .filter_map(|(k, v)| match v {
                Value::Len(b) if *k == n => Some(*b),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn varints_are_little_endian_groups_of_seven_bits() {
        // The protobuf encoding guide's examples: 1 → 01, 150 → 96 01, 300 → AC 02.
        for (v, want) in [
            (1u64, &[0x01][..]),
            (150, &[0x96, 0x01]),
            (300, &[0xAC, 0x02]),
            (
                u64::MAX,
                &[0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0x01],
            ),
        ] {
            let mut out = Vec::new();
            varint(&mut out, v);
            assert_eq!(out, want, "{v}");
        }
    }

    #[test]
    fn a_compressed_image_carries_the_bytes_as_they_are() {
        // 300 bytes: the data's length prefix is two bytes.
        let data: Vec<u8> = (0..300u32).map(|i| (i * 7 % 256) as u8).collect();
        let ns = 1_700_000_000_123_456_789;
        let mut m = Vec::new();
        compressed_image(&mut m, ns, "camera", "jpeg", &data);
        let f = fields(&m);
        assert_eq!(len_of(&f, 2), vec![&data[..]]);
        assert_eq!(len_of(&f, 3), vec![&b"jpeg"[..]]);
        assert_eq!(len_of(&f, 4), vec![&b"camera"[..]]);
        let ts = fields(len_of(&f, 1)[0]);
        assert_eq!(
            ts,
            vec![
                (1, Value::Varint(1_700_000_000)),
                (2, Value::Varint(123_456_789))
            ]
        );
        // Overhead over the JPEG bytes: tags, lengths, timestamp, names.
        assert!(m.len() - data.len() < 40, "{}", m.len() - data.len());
    }

    #[test]
    fn a_point_cloud_packs_float32_points_with_their_layout() {
        let pts = [[1.5f32, -2.0, 0.0, 0.75], [0.25, 0.5, 0.0, 3.0]];
        let mut m = Vec::new();
        point_cloud_xyz_range(&mut m, 2_000_000_001, "odom", pts.iter().copied());
        let f = fields(&m);
        assert_eq!(len_of(&f, 2), vec![&b"odom"[..]]);
        assert!(f.contains(&(4, Value::Fixed32(16u32.to_le_bytes()))));
        let layout: Vec<(String, u32, u64)> = len_of(&f, 5)
            .into_iter()
            .map(|b| {
                let pf = fields(b);
                let name = String::from_utf8(len_of(&pf, 1)[0].to_vec()).unwrap();
                let offset = pf
                    .iter()
                    .find_map(|(k, v)| match v {
                        Value::Fixed32(b) if *k == 2 => Some(u32::from_le_bytes(*b)),
                        _ => None,
                    })
                    .unwrap();
                let ty = pf
                    .iter()
                    .find_map(|(k, v)| match v {
                        Value::Varint(t) if *k == 3 => Some(*t),
                        _ => None,
                    })
                    .unwrap();
                (name, offset, ty)
            })
            .collect();
        assert_eq!(
            layout,
            vec![
                ("x".into(), 0, 7),
                ("y".into(), 4, 7),
                ("z".into(), 8, 7),
                ("range_m".into(), 12, 7)
            ]
        );
        let data = len_of(&f, 6)[0];
        let floats: Vec<f32> = data
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect();
        assert_eq!(floats, pts.concat());
        // The identity pose: orientation w = 1.
        let pose = fields(len_of(&f, 3)[0]);
        let q = fields(len_of(&pose, 2)[0]);
        assert!(q.contains(&(4, Value::Fixed64(1.0f64.to_le_bytes()))));
    }

    #[test]
    fn long_nested_messages_get_a_wider_length() {
        let mut m = Vec::new();
        message_field(&mut m, 1, |b| b.extend(std::iter::repeat_n(9u8, 200)));
        assert_eq!(&m[..3], &[0x0A, 0xC8, 0x01]);
        assert_eq!(m.len(), 3 + 200);
    }

    /// (file name, package, [(message, [(field, number, type, type name, label)])]).
    type Described = Vec<(
        String,
        String,
        Vec<(String, Vec<(String, u64, u64, String, u64)>)>,
    )>;

    fn describe(set: &[u8]) -> Described {
        let text = |b: &[u8]| String::from_utf8(b.to_vec()).unwrap();
        let num = |f: &[(u32, Value)], n: u32| {
            f.iter()
                .find_map(|(k, v)| match v {
                    Value::Varint(x) if *k == n => Some(*x),
                    _ => None,
                })
                .unwrap()
        };
        len_of(&fields(set), 1)
            .into_iter()
            .map(|file| {
                let ff = fields(file);
                let messages = len_of(&ff, 4)
                    .into_iter()
                    .map(|msg| {
                        let mf = fields(msg);
                        let fs = len_of(&mf, 2)
                            .into_iter()
                            .map(|fp| {
                                let pf = fields(fp);
                                (
                                    text(len_of(&pf, 1)[0]),
                                    num(&pf, 3),
                                    num(&pf, 5),
                                    len_of(&pf, 6).first().map(|b| text(b)).unwrap_or_default(),
                                    num(&pf, 4),
                                )
                            })
                            .collect();
                        (text(len_of(&mf, 1)[0]), fs)
                    })
                    .collect();
                (text(len_of(&ff, 1)[0]), text(len_of(&ff, 2)[0]), messages)
            })
            .collect()
    }

    #[test]
    fn the_schemas_describe_the_foxglove_field_numbers_and_types() {
        let (name, set) = compressed_image_schema();
        assert_eq!(name, "foxglove.CompressedImage");
        let d = describe(&set);
        assert_eq!(d[0].0, "google/protobuf/timestamp.proto");
        let image = &d[1].2[0];
        assert_eq!(
            (d[1].1.as_str(), image.0.as_str()),
            ("foxglove", "CompressedImage")
        );
        let s = |x: &str| x.to_string();
        // The Foxglove schema reference: timestamp 1, frame_id 4, data 2 (bytes = 12),
        // format 3 (string = 9).
        assert_eq!(
            image.1,
            vec![
                (s("timestamp"), 1, 11, s(".google.protobuf.Timestamp"), 1),
                (s("frame_id"), 4, 9, s(""), 1),
                (s("data"), 2, 12, s(""), 1),
                (s("format"), 3, 9, s(""), 1),
            ]
        );
        let (name, set) = point_cloud_schema();
        assert_eq!(name, "foxglove.PointCloud");
        let d = describe(&set);
        // Every message type a field names is defined in the set (dependencies included).
        let defined: Vec<String> = d
            .iter()
            .flat_map(|(_, pkg, ms)| ms.iter().map(move |(m, _)| format!(".{pkg}.{m}")))
            .collect();
        for (_, _, ms) in &d {
            for (_, fs) in ms {
                for (field, _, kind, type_name, _) in fs {
                    if *kind == 11 {
                        assert!(defined.contains(type_name), "{field}: {type_name}");
                    }
                }
            }
        }
        let cloud = &d.last().unwrap().2[0];
        assert_eq!(cloud.0, "PointCloud");
        assert_eq!(
            cloud.1,
            vec![
                (s("timestamp"), 1, 11, s(".google.protobuf.Timestamp"), 1),
                (s("frame_id"), 2, 9, s(""), 1),
                (s("pose"), 3, 11, s(".foxglove.Pose"), 1),
                (s("point_stride"), 4, 7, s(""), 1),
                (s("fields"), 5, 11, s(".foxglove.PackedElementField"), 3),
                (s("data"), 6, 12, s(""), 1),
            ]
        );
        assert_eq!(json_name("point_stride"), "pointStride");
    }
}
