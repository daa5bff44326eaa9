//! The TensorBoard event file read back independently of the writer: each record's
//! length and masked CRC-32C checked, the protobuf fields decoded here, and the
//! logged curves checked against the run.

use super::*;

pub(crate) fn crc32c(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in data {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 == 1 {
                (crc >> 1) ^ 0x82f6_3b78
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

pub(crate) fn masked(crc: u32) -> u32 {
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

pub(crate) fn varint(buf: &[u8], pos: &mut usize) -> u64 {
    let mut v = 0u64;
    let mut shift = 0;
    loop {
        let b = buf[*pos];
        *pos += 1;
        v |= u64::from(b & 0x7f) << shift;
        if b & 0x80 == 0 {
            return v;
        }
        shift += 7;
    }
}

/// Protobuf fields of one message: (field number, wire type, bytes or value).
pub(crate) fn fields(buf: &[u8]) -> Vec<(u64, u8, Vec<u8>)> {
    let mut out = Vec::new();
    let mut pos = 0;
    while pos < buf.len() {
        let key = varint(buf, &mut pos);
        let (field, wire) = (key >> 3, (key & 7) as u8);
        let value = match wire {
            0 => varint(buf, &mut pos).to_le_bytes().to_vec(),
            1 => {
                pos += 8;
                buf[pos - 8..pos].to_vec()
            }
            2 => {
                let len = varint(buf, &mut pos) as usize;
                pos += len;
                buf[pos - len..pos].to_vec()
            }
            5 => {
                pos += 4;
                buf[pos - 4..pos].to_vec()
            }
            w => panic!("unexpected wire type {w}"),
        };
        out.push((field, wire, value));
    }
    out
}

/// Protobuf fields of one message.
type Fields = Vec<(u64, u8, Vec<u8>)>;

/// Every event of a TensorBoard event file (record lengths and masked CRC-32Cs
/// checked): its step and the fields of each of its summary values.
pub(crate) fn events(path: &Path) -> Vec<(i64, Vec<Fields>)> {
    let bytes = std::fs::read(path).unwrap();
    let (mut pos, mut out) = (0, Vec::new());
    while pos < bytes.len() {
        let len_bytes = &bytes[pos..pos + 8];
        let len = u64::from_le_bytes(len_bytes.try_into().unwrap()) as usize;
        let len_crc = u32::from_le_bytes(bytes[pos + 8..pos + 12].try_into().unwrap());
        assert_eq!(len_crc, masked(crc32c(len_bytes)), "length CRC");
        let data = &bytes[pos + 12..pos + 12 + len];
        let data_crc =
            u32::from_le_bytes(bytes[pos + 12 + len..pos + 16 + len].try_into().unwrap());
        assert_eq!(data_crc, masked(crc32c(data)), "data CRC");
        pos += 16 + len;
        // Event: 2 = step (int64), 5 = summary { 1 = repeated Value }.
        let event = fields(data);
        let step = event
            .iter()
            .find(|f| f.0 == 2)
            .map(|f| i64::from_le_bytes(f.2[..8].try_into().unwrap()))
            .unwrap_or(0);
        let values = event
            .iter()
            .filter(|f| f.0 == 5)
            .flat_map(|(_, _, summary)| fields(summary))
            .filter(|f| f.0 == 1)
            .map(|(_, _, value)| fields(&value))
            .collect();
        out.push((step, values));
    }
    out
}

/// The tag of a summary value (field 1) and its field `number` of wire type `wire`.
pub(crate) fn tagged(value: &Fields, number: u64, wire: u8) -> Option<(String, Vec<u8>)> {
    let tag = value.iter().find(|f| f.0 == 1)?;
    let field = value.iter().find(|f| f.0 == number && f.1 == wire)?;
    Some((String::from_utf8(tag.2.clone()).unwrap(), field.2.clone()))
}

/// Every (step, tag, value) scalar (Value field 2, simple_value) of an event file.
pub(crate) fn read_scalars(path: &Path) -> Vec<(i64, String, f32)> {
    events(path)
        .into_iter()
        .flat_map(|(step, values)| {
            values.into_iter().filter_map(move |v| {
                let (tag, x) = tagged(&v, 2, 5)?;
                Some((step, tag, f32::from_le_bytes(x[..4].try_into().unwrap())))
            })
        })
        .collect()
}

/// Every (step, tag, encoded PNG) image (Value field 4, Image { 4 = encoded image }).
pub(crate) fn read_images(path: &Path) -> Vec<(i64, String, Vec<u8>)> {
    events(path)
        .into_iter()
        .flat_map(|(step, values)| {
            values.into_iter().filter_map(move |v| {
                let (tag, image) = tagged(&v, 4, 2)?;
                let png = fields(&image).into_iter().find(|f| f.0 == 4)?.2;
                Some((step, tag, png))
            })
        })
        .collect()
}

/// A PNG's width and height, decoded whole (every pixel read).
pub(crate) fn png_size(bytes: &[u8]) -> (u32, u32) {
    let mut reader = png::Decoder::new(std::io::Cursor::new(bytes))
        .read_info()
        .expect("a PNG");
    let mut pixels = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut pixels).expect("its pixels decode");
    assert!(
        pixels.iter().any(|&p| p != pixels[0]),
        "not a blank picture"
    );
    (info.width, info.height)
}

pub(crate) fn event_file(dir: &Path) -> PathBuf {
    std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .find(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("events.out.tfevents")
        })
        .expect("an event file")
}

/// The logs hold every step 0..=iterations exactly once, in one event file and in
/// `metrics.jsonl`, and the two agree.
pub(crate) fn check_logs(logdir: &Path, iterations: i64, terrains: &[&str]) {
    let events: Vec<PathBuf> = std::fs::read_dir(logdir)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("events.out.tfevents")
        })
        .collect();
    assert_eq!(events.len(), 1, "{events:?}");
    let scalars = read_scalars(&events[0]);
    check_weight_shares(&scalars, iterations, terrains);
    let steps: Vec<i64> = scalars
        .iter()
        .filter(|s| s.1 == "gps/wr")
        .map(|s| s.0)
        .collect();
    assert_eq!(steps, (0..=iterations).collect::<Vec<_>>());
    let jsonl = std::fs::read_to_string(logdir.join("metrics.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = jsonl
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let steps: Vec<i64> = lines.iter().map(|l| l["step"].as_i64().unwrap()).collect();
    assert_eq!(steps, (0..=iterations).collect::<Vec<_>>());
    for (line, step) in lines.iter().zip(0..) {
        let tb = scalars
            .iter()
            .find(|s| s.0 == step && s.1 == "gps/wr")
            .unwrap()
            .2;
        let v = line["gps/wr"].as_f64().unwrap();
        assert!(
            (v - f64::from(tb)).abs() <= 1e-6 * v.abs(),
            "step {step}: {v} vs {tb}"
        );
    }
}

/// The weight-share diagnostic, read back from the event file: at every iteration the
/// new policy's weight on guiding, earlier and its own samples sums to one, overall and
/// in each tenth of the trajectory, and each terrain GPS trained on has an effective
/// sample count (with one terrain, the mean). The shares' labelling itself is
/// `gps::weight_shares`'s hand-computed unit test.
pub(crate) fn check_weight_shares(
    scalars: &[(i64, String, f32)],
    iterations: i64,
    terrains: &[&str],
) {
    for step in 1..=iterations {
        let get = |tag: &str| {
            scalars
                .iter()
                .find(|s| s.0 == step && s.1 == tag)
                .map(|s| f64::from(s.2))
        };
        let at = |tag: &str| get(tag).unwrap_or_else(|| panic!("no {tag} at step {step}"));
        let total = at("weights/guiding") + at("weights/earlier") + at("weights/newest");
        assert!(
            (total - 1.0).abs() < 1e-4,
            "step {step}: shares sum to {total}"
        );
        for bin in 0..10 {
            let total: f64 = ["guiding", "earlier", "newest"]
                .iter()
                .map(|g| at(&format!("weights/{g}_by_time/{bin}")))
                .sum();
            assert!(
                (total - 1.0).abs() < 1e-4,
                "step {step} tenth {bin}: {total}"
            );
        }
        assert!(at("weights/newest") > 0.0, "step {step}");
        let counts: Vec<f64> = terrains
            .iter()
            .filter_map(|t| get(&format!("weights/effective_samples/{t}")))
            .collect();
        assert!(!counts.is_empty(), "step {step}: no effective sample count");
        for &ess in &counts {
            assert!((1.0 - 1e-6..=200.0).contains(&ess), "{ess}");
        }
        let mean = counts.iter().sum::<f64>() / counts.len() as f64;
        let logged = at("gps/effective_samples");
        assert!((mean - logged).abs() < 1e-3 * logged, "{mean} vs {logged}");
    }
}
