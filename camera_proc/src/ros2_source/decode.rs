//! Turning `sensor_msgs/Image` pixels into the frame's RGB8 and millimetre depth: the
//! encodings the RealSense ROS driver (and most RGB-D drivers) publish.

use ros2_io::msg::sensor_msgs::Image;

/// Colour encodings taken.
pub const COLOR_ENCODINGS: &[&str] = &["rgb8", "bgr8"];
/// Depth encodings taken: `16UC1` millimetres (RealSense), `32FC1` metres (simulators, some
/// drivers).
pub const DEPTH_ENCODINGS: &[&str] = &["16UC1", "32FC1"];

/// An image whose pixels cannot be taken as they are; the message names the topic.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("topic `{topic}`: {problem}")]
pub struct BadImage {
    pub topic: String,
    pub problem: String,
}

fn bad(topic: &str, problem: String) -> BadImage {
    BadImage {
        topic: topic.to_string(),
        problem,
    }
}

/// Checks that `step` and the data length fit `width x height` of `bytes_per_pixel`.
fn check_layout(topic: &str, image: &Image, bytes_per_pixel: usize) -> Result<usize, BadImage> {
    let (w, h) = (image.width as usize, image.height as usize);
    if w == 0 || h == 0 {
        return Err(bad(topic, format!("empty {w}x{h} image")));
    }
    let step = image.step as usize;
    if step < w * bytes_per_pixel {
        return Err(bad(
            topic,
            format!(
                "step {step} is shorter than a {w}-pixel row of `{}` ({} bytes)",
                image.encoding,
                w * bytes_per_pixel
            ),
        ));
    }
    if image.data.len() < step * (h - 1) + w * bytes_per_pixel {
        return Err(bad(
            topic,
            format!(
                "{} bytes of data for {h} rows of step {step}",
                image.data.len()
            ),
        ));
    }
    Ok(step)
}

/// Colour as packed RGB8 rows.
pub fn color(topic: &str, image: &Image) -> Result<Vec<u8>, BadImage> {
    let swap = match image.encoding.as_str() {
        "rgb8" => false,
        "bgr8" => true,
        other => {
            return Err(bad(
                topic,
                format!(
                    "encoding `{other}` is not a colour encoding this source takes ({})",
                    COLOR_ENCODINGS.join(", ")
                ),
            ));
        }
    };
    let step = check_layout(topic, image, 3)?;
    let (w, h) = (image.width as usize, image.height as usize);
    let mut out = Vec::with_capacity(w * h * 3);
    for row in image.data.chunks(step).take(h) {
        let row = &row[..w * 3];
        if swap {
            out.extend(row.chunks_exact(3).flat_map(|p| [p[2], p[1], p[0]]));
        } else {
            out.extend_from_slice(row);
        }
    }
    Ok(out)
}

/// Depth in millimetres (0 = no reading).
pub fn depth_mm(topic: &str, image: &Image) -> Result<Vec<u16>, BadImage> {
    let (w, h) = (image.width as usize, image.height as usize);
    let big = image.is_bigendian != 0;
    match image.encoding.as_str() {
        "16UC1" | "mono16" => {
            let step = check_layout(topic, image, 2)?;
            let mut out = Vec::with_capacity(w * h);
            for row in image.data.chunks(step).take(h) {
                out.extend(row[..w * 2].chunks_exact(2).map(|b| {
                    let b = [b[0], b[1]];
                    if big {
                        u16::from_be_bytes(b)
                    } else {
                        u16::from_le_bytes(b)
                    }
                }));
            }
            Ok(out)
        }
        "32FC1" => {
            let step = check_layout(topic, image, 4)?;
            let mut out = Vec::with_capacity(w * h);
            for row in image.data.chunks(step).take(h) {
                out.extend(row[..w * 4].chunks_exact(4).map(|b| {
                    let b = [b[0], b[1], b[2], b[3]];
                    let m = if big {
                        f32::from_be_bytes(b)
                    } else {
                        f32::from_le_bytes(b)
                    };
                    metres_to_mm(m)
                }));
            }
            Ok(out)
        }
        other => Err(bad(
            topic,
            format!(
                "encoding `{other}` is not a depth encoding this source takes ({})",
                DEPTH_ENCODINGS.join(", ")
            ),
        )),
    }
}

/// NaN, infinity and non-positive depths are no reading; beyond 65.535 m saturates.
fn metres_to_mm(m: f32) -> u16 {
    if m.is_finite() && m > 0.0 {
        (m * 1000.0).round().min(u16::MAX as f32) as u16
    } else {
        0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(encoding: &str, width: u32, height: u32, step: u32, data: Vec<u8>) -> Image {
        Image {
            height,
            width,
            encoding: encoding.into(),
            step,
            data,
            ..Image::default()
        }
    }

    #[test]
    fn bgr8_becomes_rgb_and_row_padding_is_skipped() {
        // 2x2 with rows padded to 8 bytes.
        let data = vec![1, 2, 3, 4, 5, 6, 0, 0, 7, 8, 9, 10, 11, 12, 0, 0];
        let rgb = color("/c", &image("bgr8", 2, 2, 8, data.clone())).unwrap();
        assert_eq!(rgb, [3, 2, 1, 6, 5, 4, 9, 8, 7, 12, 11, 10]);
        let rgb = color("/c", &image("rgb8", 2, 2, 8, data)).unwrap();
        assert_eq!(rgb, [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12]);
    }

    #[test]
    fn an_unsupported_encoding_names_the_topic_and_what_is_taken() {
        let e = color("/camera/color/image_raw", &image("mono8", 1, 1, 1, vec![0])).unwrap_err();
        assert_eq!(e.topic, "/camera/color/image_raw");
        assert!(
            e.to_string().contains("`mono8`") && e.to_string().contains("rgb8, bgr8"),
            "{e}"
        );
        let e = depth_mm("/d", &image("rgb8", 1, 1, 3, vec![0; 3])).unwrap_err();
        assert!(e.to_string().contains("16UC1, 32FC1"), "{e}");
    }

    #[test]
    fn short_data_or_rows_are_errors_not_garbage() {
        let e = color("/c", &image("rgb8", 2, 2, 6, vec![0; 11])).unwrap_err();
        assert!(e.problem.contains("11 bytes"), "{e}");
        let e = color("/c", &image("rgb8", 2, 2, 5, vec![0; 12])).unwrap_err();
        assert!(e.problem.contains("step 5"), "{e}");
        assert!(depth_mm("/d", &image("16UC1", 0, 2, 0, vec![])).is_err());
    }

    #[test]
    fn depth_in_millimetres_and_metres_both_become_millimetres() {
        let mm = depth_mm("/d", &image("16UC1", 2, 1, 4, vec![0xe8, 0x03, 0x00, 0x00])).unwrap();
        assert_eq!(mm, [1000, 0]);
        let be = Image {
            is_bigendian: 1,
            ..image("16UC1", 1, 1, 2, vec![0x03, 0xe8])
        };
        assert_eq!(depth_mm("/d", &be).unwrap(), [1000]);
        let data: Vec<u8> = [0.4567f32, f32::NAN, -1.0, 0.0]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        assert_eq!(
            depth_mm("/d", &image("32FC1", 4, 1, 16, data)).unwrap(),
            [457, 0, 0, 0]
        );
    }
}
