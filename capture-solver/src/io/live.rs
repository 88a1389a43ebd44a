//! The live feed's wire format: centroid frames in the `.cst` record layout, framed, over
//! TCP or UDP (schema `capture-solver/live-centroids/v1`).
//!
//! ## Layout
//! ```text
//! header   the .cst file's first bytes: magic b"CSTAKE01", u32 N, N bytes of JSON header
//!          (rate_hz, cameras, labels; frame_count may be null)
//! frame    u32 L (little-endian), then L bytes: u32 frame number, then (L − 4) / 32
//!          records in the .cst layout (see [`super::centroids`]), sorted by camera, each
//!          carrying the same frame number; a frame without centroids is L = 4
//! end      u32 0: the take is over (a TCP sender may also just close the connection)
//! ```
//! Over TCP the messages follow one another on the stream. Over UDP each message is one
//! datagram: the first is the header, each later one a frame or the end (at most
//! [`MAX_DATAGRAM_BYTES`], about 2000 centroids a frame).

use std::io::{Read, Write};

use super::centroids::{decode_record, encode_record, CentroidReader, MAGIC, RECORD_BYTES};
use super::IoError;
use crate::take::{Centroid, CentroidFrame, TakeInfo};

/// Largest frame message accepted, bytes (longer ones are taken for a corrupt length).
pub const MAX_FRAME_BYTES: u32 = 16 << 20;
/// Largest UDP datagram a frame may take (IPv4's limit).
pub const MAX_DATAGRAM_BYTES: usize = 65_507;

/// The header message: the same bytes as a `.cst` file's header.
pub fn encode_header(info: &TakeInfo) -> std::io::Result<Vec<u8>> {
    let json = serde_json::to_vec(info).map_err(std::io::Error::other)?;
    let mut out = Vec::with_capacity(12 + json.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(&json);
    Ok(out)
}

/// Reads and checks a header message from a stream (or one datagram's bytes).
pub fn read_header<R: Read>(input: R, what: &str) -> Result<TakeInfo, IoError> {
    Ok(CentroidReader::new(input, what)?.info().clone())
}

/// One frame's message: length, frame number, records (the first `cameras` cameras).
pub fn encode_frame(frame: &CentroidFrame, cameras: usize) -> Vec<u8> {
    let n: usize = (0..frame.camera_count().min(cameras))
        .map(|c| frame.camera(c).len())
        .sum();
    let len = 4 + n * RECORD_BYTES;
    let mut out = Vec::with_capacity(4 + len);
    out.extend_from_slice(&(len as u32).to_le_bytes());
    out.extend_from_slice(&frame.frame.to_le_bytes());
    for camera in 0..frame.camera_count().min(cameras) {
        for c in frame.camera(camera) {
            out.extend_from_slice(&encode_record(frame.frame, camera as u16, c));
        }
    }
    out
}

/// The end message.
pub fn encode_end() -> [u8; 4] {
    0_u32.to_le_bytes()
}

/// Parses a frame message's body (after its length): frame number and records, checked
/// against the header. `what` names the source and the message in errors (the byte offset
/// of an error is within the body).
pub fn decode_frame(body: &[u8], info: &TakeInfo, what: &str) -> Result<CentroidFrame, IoError> {
    let bad = |offset: usize, msg: String| IoError::Format {
        what: what.to_owned(),
        offset,
        msg,
    };
    if body.len() < 4 || (body.len() - 4) % RECORD_BYTES != 0 {
        return Err(bad(
            0,
            format!(
                "{} bytes is not a frame number and whole {RECORD_BYTES}-byte records",
                body.len()
            ),
        ));
    }
    let frame = u32::from_le_bytes([body[0], body[1], body[2], body[3]]);
    let mut per_camera: Vec<Vec<Centroid>> = vec![Vec::new(); info.cameras.len()];
    let mut last_camera = 0_u16;
    for (k, rec) in body[4..].chunks_exact(RECORD_BYTES).enumerate() {
        let offset = 4 + k * RECORD_BYTES;
        let mut r = [0_u8; RECORD_BYTES];
        r.copy_from_slice(rec);
        let (f, camera, c) = decode_record(&r, info).map_err(|m| bad(offset, m))?;
        if f != frame {
            return Err(bad(
                offset,
                format!("a record of frame {f} in frame {frame}"),
            ));
        }
        if camera < last_camera {
            return Err(bad(offset, format!(
                "frame {frame}: records out of order (camera {camera} after {last_camera}): sorted by camera"
            )));
        }
        last_camera = camera;
        if let Some(list) = per_camera.get_mut(usize::from(camera)) {
            list.push(c);
        }
    }
    Ok(CentroidFrame::from_cameras(frame, per_camera))
}

/// Reads the next message of a stream: a frame, or `None` at the end message or when the
/// stream closes between messages. `what` names the source and the message in errors;
/// `buf` is reused between calls.
pub fn read_frame<R: Read>(
    input: &mut R,
    info: &TakeInfo,
    what: &str,
    buf: &mut Vec<u8>,
) -> Result<Option<CentroidFrame>, IoError> {
    let bad = |msg: String| IoError::Format {
        what: what.to_owned(),
        offset: 0,
        msg,
    };
    let mut len = [0_u8; 4];
    let mut got = 0;
    while got < 4 {
        match input.read(&mut len[got..]) {
            Ok(0) if got == 0 => return Ok(None),
            Ok(0) => return Err(bad("the stream closed inside a length".into())),
            Ok(k) => got += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(bad(format!("read failed: {e}"))),
        }
    }
    let n = u32::from_le_bytes(len);
    if n == 0 {
        return Ok(None);
    }
    if n > MAX_FRAME_BYTES {
        return Err(bad(format!("length {n} is implausible")));
    }
    buf.resize(n as usize, 0);
    input
        .read_exact(buf)
        .map_err(|e| bad(format!("the stream ended inside a frame of {n} bytes: {e}")))?;
    decode_frame(buf, info, what).map(Some)
}

/// Parses one datagram after the header: a frame, or `None` for the end message. `what`
/// names the source and the datagram in errors.
pub fn decode_datagram(
    datagram: &[u8],
    info: &TakeInfo,
    what: &str,
) -> Result<Option<CentroidFrame>, IoError> {
    let bad = |msg: String| IoError::Format {
        what: what.to_owned(),
        offset: 0,
        msg,
    };
    if datagram.len() < 4 {
        return Err(bad(format!(
            "{} bytes, shorter than a length",
            datagram.len()
        )));
    }
    let n = u32::from_le_bytes([datagram[0], datagram[1], datagram[2], datagram[3]]) as usize;
    if n == 0 {
        return Ok(None);
    }
    if n != datagram.len() - 4 {
        return Err(bad(format!(
            "length {n} but the datagram holds {} bytes after it",
            datagram.len() - 4
        )));
    }
    decode_frame(&datagram[4..], info, what).map(Some)
}

/// Writes `bytes` and flushes (one message).
pub fn send<W: Write>(out: &mut W, bytes: &[u8]) -> std::io::Result<()> {
    out.write_all(bytes)?;
    out.flush()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn info() -> TakeInfo {
        TakeInfo {
            schema: super::super::centroids::SCHEMA.into(),
            rate_hz: 240.0,
            cameras: vec!["a".into(), "b".into()],
            labels: vec!["M".into()],
            frame_count: None,
        }
    }

    #[test]
    fn frames_read_back_as_written_over_a_stream() {
        let info = info();
        let c = |x: f64, label: Option<u32>| Centroid {
            x_px: x,
            y_px: 2.0 * x,
            radius_px: Some(1.5),
            label,
        };
        let frames = vec![
            CentroidFrame::from_cameras(0, vec![vec![c(1.0, Some(0))], vec![c(2.0, None)]]),
            CentroidFrame::from_cameras(1, vec![Vec::new(), Vec::new()]),
            CentroidFrame::from_cameras(2, vec![vec![c(3.0, None), c(4.0, None)], Vec::new()]),
        ];
        let mut wire = encode_header(&info).expect("header");
        for f in &frames {
            wire.extend(encode_frame(f, 2));
        }
        wire.extend(encode_end());
        wire.extend(encode_frame(&frames[0], 2)); // after the end: not read
        let mut input = std::io::Cursor::new(wire);
        assert_eq!(read_header(&mut input, "wire").expect("header"), info);
        let mut buf = Vec::new();
        let mut back = Vec::new();
        while let Some(f) = read_frame(&mut input, &info, "wire", &mut buf).expect("frame") {
            back.push(f);
        }
        assert_eq!(back, frames);
        let datagram = encode_frame(&frames[2], 2);
        assert_eq!(
            decode_datagram(&datagram, &info, "udp").expect("datagram"),
            Some(frames[2].clone())
        );
        assert_eq!(
            decode_datagram(&encode_end(), &info, "udp").expect("end"),
            None
        );
    }

    #[test]
    fn bad_messages_are_errors_naming_the_message() {
        let info = info();
        let f = CentroidFrame::from_cameras(
            7,
            vec![vec![Centroid {
                x_px: 1.0,
                y_px: 1.0,
                radius_px: None,
                label: Some(5),
            }]],
        );
        let e =
            decode_datagram(&encode_frame(&f, 2), &info, "udp datagram 3").expect_err("label 5");
        assert!(
            e.to_string().contains("datagram 3: byte 4") && e.to_string().contains("label id 5"),
            "{e}"
        );
        let mut short = encode_frame(&f, 2);
        short.truncate(10);
        let e = read_frame(
            &mut short.as_slice(),
            &info,
            "tcp message 1",
            &mut Vec::new(),
        )
        .expect_err("truncated");
        assert!(e.to_string().contains("tcp message 1"), "{e}");
        let e = decode_datagram(&[9, 0, 0, 0, 1], &info, "udp").expect_err("length");
        assert!(e.to_string().contains("length 9"), "{e}");
    }
}
