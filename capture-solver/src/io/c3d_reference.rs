//! The whole-file C3D reader as it was before [`super::C3dReader`]: a reference the
//! streaming reader is tested against (same `C3dFile`s, same errors) on every sample file.
//! Test-only; the header and parameter parsing it shares with the reader are the
//! reader's own functions.

use glam::DVec3;

use super::{
    block_word, decode_f32, decode_i16, long_field, parse_parameters, trim_label, AnalogData,
    C3dFile, Header, HeaderEvent, Parameters, PointData, Processor, Reader, RotationData, BLOCK,
};
use crate::io::IoError;

/// Parses the bytes of a C3D file at once (the reader before streaming).
pub(super) fn parse_c3d(data: &[u8], what: &str) -> Result<C3dFile, IoError> {
    let mut r = Reader {
        data,
        len: data.len(),
        what,
        processor: Processor::Intel,
        short: std::cell::Cell::new(false),
    };
    let param_block = r.u8(0, "header: parameter block number")? as usize;
    let key = r.u8(1, "header: key")?;
    if key != 0x50 {
        return Err(r.err(1, format!("header key is {key:#04x}, a C3D file has 0x50")));
    }
    if param_block == 0 {
        return Err(r.err(0, "parameter block number is 0 (blocks count from 1)"));
    }
    let param_start = (param_block - 1) * BLOCK;
    let code = r.u8(param_start + 3, "parameter section: processor type")?;
    r.processor = Processor::from_code(code).ok_or_else(|| {
        r.err(
            param_start + 3,
            format!(
                "byte {} is {code}, not a C3D processor type (84 Intel, 85 DEC, 86 MIPS): it is byte 4 \
                 of the parameter section at block {param_block}, where the header's first byte points: \
                 that pointer is bad (or the file is not C3D)",
                param_start + 3
            ),
        )
    })?;
    if data.len() < BLOCK {
        return Err(r.err(
            data.len(),
            format!(
                "the header needs {BLOCK} bytes, the file has {}",
                data.len()
            ),
        ));
    }

    // Header words (word n at byte 2(n−1)).
    let n_points = r.u16(2, "header: point count")? as usize;
    let n_analog_total = r.u16(4, "header: analog samples per frame")? as usize;
    let first_frame = r.u16(6, "header: first frame")? as u32;
    let last_frame = r.u16(8, "header: last frame")? as u32;
    let max_gap = r.u16(10, "header: max interpolation gap")?;
    let header_scale = r.f32(12, "header: scale")?;
    let data_block = r.u16(16, "header: data start block")? as usize;
    let analog_per_frame = r.u16(18, "header: analog samples per channel")? as usize;
    let rate = r.f32(20, "header: frame rate")?;
    let four_char = r.u16(298, "header: event label format")? == 12345;
    let n_events = r.u16(300, "header: event count")? as usize;
    let mut events = Vec::new();
    for e in 0..n_events.min(18) {
        let time = r.f32(304 + 4 * e, "header: event time")?;
        let display = r.u8(376 + e, "header: event display flag")? != 0;
        let label = trim_label(r.bytes(396 + 4 * e, 4, "header: event label")?);
        events.push(HeaderEvent {
            time_secs: time,
            display,
            label,
        });
    }

    let parameters = parse_parameters(&r, param_start)?;

    // Point layout.
    let scale = parameters
        .number("POINT", "SCALE")
        .map_or(f64::from(header_scale), |s| s);
    let float_points = if scale == 0.0 {
        header_scale < 0.0
    } else {
        scale < 0.0
    };
    let scale_abs = if scale == 0.0 {
        f64::from(header_scale.abs())
    } else {
        scale.abs()
    };
    let mut frames = if last_frame >= first_frame {
        (last_frame - first_frame + 1) as usize
    } else {
        0
    };
    let mut first = first_frame;
    if let (Some(start), Some(end)) = (
        long_field(&parameters, "ACTUAL_START_FIELD"),
        long_field(&parameters, "ACTUAL_END_FIELD"),
    ) {
        // The TRIAL fields are authoritative when the header saturates (> 65 535 frames).
        if end >= start && (end - start + 1) as usize > frames && last_frame == 65535 {
            frames = (end - start + 1) as usize;
            first = start;
        }
    }
    // Header word 3 is channels × samples per frame; a few writers (MotionMonitor) store
    // the channel count there instead, which is not a multiple of word 10: then
    // ANALOG:USED gives the channels.
    let channels = match n_analog_total.checked_div(analog_per_frame) {
        Some(c) if c * analog_per_frame == n_analog_total => c,
        Some(_) => parameters
            .number("ANALOG", "USED")
            .map_or(0, |u| u.max(0.0) as usize),
        None => 0,
    };
    if data_block == 0 && (frames > 0 && (n_points > 0 || n_analog_total > 0)) {
        return Err(r.err(16, "data start block is 0 (blocks count from 1)"));
    }
    let data_start = data_block.saturating_sub(1) * BLOCK;
    let word = if float_points { 4 } else { 2 };
    let analog_format_unsigned = parameters
        .string("ANALOG", "FORMAT")
        .is_some_and(|s| s.trim().eq_ignore_ascii_case("UNSIGNED"));
    let frame_bytes = (n_points * 4 + channels * analog_per_frame) * word;
    // A frame of no data takes no bytes, so the file's length cannot bound the count:
    // more frames than the 16-bit header holds are refused rather than taken on trust.
    if frame_bytes == 0 && frames > 65535 {
        return Err(r.err(
            16,
            format!(
                "{frames} frames (TRIAL:ACTUAL_START_FIELD..ACTUAL_END_FIELD) of no data \
                 (0 points, 0 analog channels): the file cannot hold that many, refused as corrupt"
            ),
        ));
    }
    let needed = frame_bytes
        .checked_mul(frames)
        .and_then(|b| b.checked_add(data_start))
        .ok_or_else(|| r.err(16, "data section size overflows"))?;
    if needed > data.len() {
        return Err(r.err(
            data.len(),
            format!(
                "data section truncated: {frames} frames of {frame_bytes} bytes from byte \
                 {data_start} need {needed} bytes, the file has {}",
                data.len()
            ),
        ));
    }

    let mut labels = parameters.strings_multi("POINT", "LABELS");
    labels.resize(n_points, String::new());
    let mut descriptions = parameters.strings_multi("POINT", "DESCRIPTIONS");
    descriptions.resize(n_points, String::new());
    let units = parameters
        .string("POINT", "UNITS")
        .unwrap_or_else(|| "mm".to_owned());

    let n = n_points * frames;
    let mut positions = Vec::with_capacity(n);
    let mut residuals = Vec::with_capacity(n);
    let mut camera_masks = Vec::with_capacity(n);
    let mut analog_values = Vec::with_capacity(channels * analog_per_frame * frames);
    let mut non_finite = Vec::new();
    let mut sign_bit_missing = 0usize;
    let p = r.processor;
    // With nothing stored per frame there is nothing to read (and the TRIAL fields may
    // claim billions of frames).
    let frames_to_read = if frame_bytes == 0 { 0 } else { frames };
    for f in 0..frames_to_read {
        let base = data_start + f * frame_bytes;
        let frame = data
            .get(base..base + frame_bytes)
            .ok_or_else(|| r.err(base, "data section truncated"))?;
        for pt in 0..n_points {
            let off = pt * 4 * word;
            let (xyz, w_word, missing) = if float_points {
                let v = |k: usize| {
                    let o = off + 4 * k;
                    decode_f32(p, [frame[o], frame[o + 1], frame[o + 2], frame[o + 3]])
                };
                let w = v(3);
                // The fourth float's integer part is the 16-bit word. A negative value is a
                // missing sample whatever its integer part, and so is a word with the
                // int16 sign bit set (≥ 32768: Vicon writes 65535.0, i.e. −1 as an int16,
                // at the origin for a missing sample). A value outside 16 bits carries no
                // mask or residual (ezc3d reads it as mask 0, residual 0, and so do we).
                let word = if w.abs() < 65536.0 { w as i32 } else { 0 };
                let sign_bit = word >= 32768;
                if sign_bit {
                    sign_bit_missing += 1;
                }
                ([v(0), v(1), v(2)].map(f64::from), word, w < 0.0 || sign_bit)
            } else {
                let v = |k: usize| {
                    let o = off + 2 * k;
                    decode_i16(p, [frame[o], frame[o + 1]])
                };
                let s = scale_abs;
                (
                    [
                        f64::from(v(0)) * s,
                        f64::from(v(1)) * s,
                        f64::from(v(2)) * s,
                    ],
                    i32::from(v(3)),
                    v(3) < 0,
                )
            };
            camera_masks.push(((w_word >> 8) & 0x7f) as u8);
            if missing {
                positions.push(None);
                residuals.push(-1.0);
            } else if xyz.iter().all(|c| c.is_finite()) {
                positions.push(Some(DVec3::from_array(xyz)));
                residuals.push(f64::from(w_word & 0xff) * scale_abs);
            } else {
                // NaN or infinite coordinates with a valid residual (model outputs in some
                // Vicon files): a missing sample, counted.
                positions.push(None);
                residuals.push(-1.0);
                non_finite.push(base + off);
            }
        }
        let a0 = n_points * 4 * word;
        for k in 0..channels * analog_per_frame {
            let o = a0 + k * word;
            let v = if float_points {
                decode_f32(p, [frame[o], frame[o + 1], frame[o + 2], frame[o + 3]])
            } else if analog_format_unsigned {
                f32::from(decode_i16(p, [frame[o], frame[o + 1]]) as u16)
            } else {
                f32::from(decode_i16(p, [frame[o], frame[o + 1]]))
            };
            analog_values.push(v);
        }
    }

    let rotations = read_rotations(&r, &parameters, frames, f64::from(rate))?;

    Ok(C3dFile {
        header: Header {
            processor: r.processor,
            integer_points: !float_points,
            max_interpolation_gap: max_gap,
            four_char_event_labels: four_char,
            events,
        },
        parameters,
        points: PointData {
            labels,
            descriptions,
            units,
            rate_hz: f64::from(rate),
            first_frame: first,
            frames,
            scale: scale_abs,
            non_finite_offsets: non_finite,
            sign_bit_missing,
            data_end: needed,
            positions,
            residuals,
            camera_masks,
        },
        analog: AnalogData {
            channels,
            samples_per_frame: analog_per_frame,
            values: analog_values,
        },
        rotations,
    })
}

/// The `ROTATION` section as the whole-file reader read it.
fn read_rotations(
    r: &Reader<'_>,
    parameters: &Parameters,
    frames: usize,
    point_rate: f64,
) -> Result<RotationData, IoError> {
    let used = parameters
        .number("ROTATION", "USED")
        .map_or(0, |u| u.max(0.0) as usize);
    if used == 0 {
        return Ok(RotationData::default());
    }
    let field = |name: &str| {
        r.err(
            0,
            format!("ROTATION:USED is {used} but ROTATION:{name} is missing or invalid"),
        )
    };
    let start_block = block_word(parameters, "ROTATION", "DATA_START")
        .filter(|&b| b > 0)
        .ok_or_else(|| field("DATA_START"))?;
    let ratio = match parameters.number("ROTATION", "RATIO") {
        Some(v) if v >= 1.0 => v as usize,
        Some(_) => return Err(field("RATIO")),
        None => {
            let rate = parameters
                .number("ROTATION", "RATE")
                .ok_or_else(|| field("RATIO (or RATE)"))?;
            let k = (rate / point_rate).round();
            if !(k >= 1.0 && k.is_finite()) {
                return Err(field("RATE"));
            }
            k as usize
        }
    };
    let mut labels = parameters.strings_multi("ROTATION", "LABELS");
    labels.resize(used, String::new());
    let mut descriptions = parameters.strings_multi("ROTATION", "DESCRIPTIONS");
    descriptions.resize(used, String::new());
    let start = (start_block - 1) * BLOCK;
    let rot_frames = frames.checked_mul(ratio).ok_or_else(|| field("RATIO"))?;
    let n = rot_frames.checked_mul(used).ok_or_else(|| field("USED"))?;
    let bytes = r.bytes(
        start,
        n.saturating_mul(68),
        &format!(
            "ROTATION section ({rot_frames} frames × {used} bodies × 17 floats from block \
             {start_block}, ROTATION:DATA_START)"
        ),
    )?;
    let mut matrices = Vec::with_capacity(n);
    let mut reliabilities = Vec::with_capacity(n);
    for rec in bytes.chunks_exact(68) {
        let v = |k: usize| {
            let o = 4 * k;
            f64::from(decode_f32(
                r.processor,
                [rec[o], rec[o + 1], rec[o + 2], rec[o + 3]],
            ))
        };
        let reliability = v(16);
        let mut m = [0.0; 16];
        for (k, x) in m.iter_mut().enumerate() {
            *x = v(k);
        }
        if reliability >= 0.0 && m.iter().all(|x| x.is_finite()) {
            matrices.push(Some(m));
            reliabilities.push(reliability);
        } else {
            matrices.push(None);
            reliabilities.push(-1.0);
        }
    }
    Ok(RotationData {
        labels,
        descriptions,
        ratio,
        frames: rot_frames,
        matrices,
        reliabilities,
    })
}
