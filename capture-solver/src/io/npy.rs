//! Minimal writer and reader of NumPy `.npy` files (format 1.0, little-endian f64, C order),
//! so that ground truth opens with `numpy.load` and nothing else.

use std::io::{Read, Write};

use super::IoError;

/// Writes an `f64` array of the given shape. `data.len()` must equal the shape's product.
pub fn write_f64<W: Write>(w: W, shape: &[usize], data: &[f64]) -> std::io::Result<()> {
    write_f64_values(w, shape, data.iter().copied())
}

/// Writes an `f64` array of the given shape from its values in C order, as they come (no
/// copy of the array is made).
pub fn write_f64_values<W: Write>(
    mut w: W,
    shape: &[usize],
    values: impl IntoIterator<Item = f64>,
) -> std::io::Result<()> {
    write_f64_header(&mut w, shape)?;
    for v in values {
        w.write_all(&v.to_le_bytes())?;
    }
    Ok(())
}

/// Writes the header of an `f64` array of the given shape: the values follow, little-endian,
/// in C order (an array written as it is made).
pub fn write_f64_header<W: Write>(mut w: W, shape: &[usize]) -> std::io::Result<()> {
    let shape_text = match shape {
        [n] => format!("({n},)"),
        dims => format!(
            "({})",
            dims.iter()
                .map(ToString::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut header = format!("{{'descr': '<f8', 'fortran_order': False, 'shape': {shape_text}, }}");
    // Magic (6) + version (2) + header length (2) + header, padded to 64 bytes, ending in \n.
    let unpadded = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - unpadded % 64) % 64));
    header.push('\n');
    w.write_all(b"\x93NUMPY\x01\x00")?;
    let len = u16::try_from(header.len())
        .map_err(|_| std::io::Error::other("npy header longer than 65535 bytes"))?;
    w.write_all(&len.to_le_bytes())?;
    w.write_all(header.as_bytes())
}

/// Reads an `f64` array written by [`write_f64`] (or by numpy with dtype `<f8`, C order).
pub fn read_f64<R: Read>(mut r: R, what: &str) -> Result<(Vec<usize>, Vec<f64>), IoError> {
    let bad = |offset: usize, msg: &str| IoError::Format {
        what: what.to_owned(),
        offset,
        msg: msg.to_owned(),
    };
    let mut pre = [0_u8; 10];
    r.read_exact(&mut pre)
        .map_err(|_| bad(0, "truncated npy preamble"))?;
    if &pre[..6] != b"\x93NUMPY" || pre[6] != 1 {
        return Err(bad(0, "not an npy 1.x file"));
    }
    let len = u16::from_le_bytes([pre[8], pre[9]]) as usize;
    let mut header = vec![0_u8; len];
    r.read_exact(&mut header)
        .map_err(|_| bad(10, "truncated npy header"))?;
    let header = String::from_utf8_lossy(&header);
    if !header.contains("'descr': '<f8'") || !header.contains("'fortran_order': False") {
        return Err(bad(10, "only little-endian f64 in C order is read"));
    }
    let shape_text = header
        .split("'shape': (")
        .nth(1)
        .and_then(|s| s.split(')').next())
        .ok_or_else(|| bad(10, "npy header has no shape"))?;
    let shape = shape_text
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(str::parse::<usize>)
        .collect::<Result<Vec<_>, _>>()
        .map_err(|_| bad(10, "npy shape is not a tuple of integers"))?;
    let count = shape
        .iter()
        .try_fold(1_usize, |a, &b| a.checked_mul(b))
        .ok_or_else(|| bad(10, "npy shape overflows"))?;
    let needed = count
        .checked_mul(8)
        .ok_or_else(|| bad(10, "npy shape overflows"))?;
    let mut bytes = Vec::new();
    r.read_to_end(&mut bytes)
        .map_err(|e| bad(10 + len, &format!("read failed: {e}")))?;
    if bytes.len() != needed {
        return Err(bad(
            10 + len,
            &format!("npy data has {} bytes, shape needs {needed}", bytes.len()),
        ));
    }
    let data = bytes
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
        .collect();
    Ok((shape, data))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_shape_of_more_bytes_than_usize_holds_is_refused() {
        // 2 × 2^61 elements: the count fits in usize, its 8 bytes each do not.
        let header =
            "{'descr': '<f8', 'fortran_order': False, 'shape': (2, 2305843009213693952), }";
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        b.extend((header.len() as u16).to_le_bytes());
        b.extend(header.as_bytes());
        let e = read_f64(b.as_slice(), "t.npy").expect_err("overflow");
        assert!(e.to_string().contains("npy shape overflows"), "{e}");
    }

    #[test]
    fn round_trip_and_header_alignment() {
        let data: Vec<f64> = (0..24).map(|i| f64::from(i) * 0.5).collect();
        let mut buf = Vec::new();
        write_f64(&mut buf, &[2, 4, 3], &data).expect("write");
        let header_len = u16::from_le_bytes([buf[8], buf[9]]) as usize;
        assert_eq!((10 + header_len) % 64, 0);
        let (shape, back) = read_f64(buf.as_slice(), "t").expect("read");
        assert_eq!(shape, vec![2, 4, 3]);
        assert_eq!(back, data);
        assert!(read_f64(&buf[..buf.len() - 3], "t").is_err());
        assert!(read_f64(&buf[..5], "t").is_err());
    }
}
