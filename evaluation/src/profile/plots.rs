//! PNG plots of a profile: a latency histogram per stage, and a timeline of end-to-end
//! latency and perception rate. Drawn with plotters into an RGB buffer, encoded with `image`.

use super::report::{Analysis, StageStats};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// File name of the histograms.
pub const HISTOGRAMS: &str = "latency_histograms.png";
/// File name of the timeline.
pub const TIMELINE: &str = "timeline.png";

/// Why a plot could not be written.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// No font for the text.
    #[error(transparent)]
    Font(#[from] super::font::FontError),
    /// The font file is not a usable font.
    #[error("font: the DejaVu Sans file is not a valid font")]
    InvalidFont,
    /// Drawing failed.
    #[error("drawing {file}: {reason}")]
    Draw {
        /// The plot.
        file: String,
        /// plotters' reason.
        reason: String,
    },
    /// Encoding or writing the PNG failed.
    #[error("writing {path}: {reason}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The reason.
        reason: String,
    },
}

const FONT: &str = "sans-serif";
const BINS: usize = 40;

/// Writes both plots into `dir`; returns their paths.
pub fn write_all(analysis: &Analysis, dir: &Path) -> Result<Vec<PathBuf>, PlotError> {
    register_font()?;
    let hist = dir.join(HISTOGRAMS);
    render(&hist, (1800, 1000), |root| {
        histograms(root, &analysis.stages)
    })?;
    let timeline_path = dir.join(TIMELINE);
    render(&timeline_path, (1600, 1200), |root| {
        timeline(root, analysis)
    })?;
    Ok(vec![hist, timeline_path])
}

fn register_font() -> Result<(), PlotError> {
    static DONE: OnceLock<bool> = OnceLock::new();
    if let Some(&ok) = DONE.get() {
        return if ok {
            Ok(())
        } else {
            Err(PlotError::InvalidFont)
        };
    }
    let bytes = super::font::load()?;
    let ok = plotters::style::register_font(FONT, FontStyle::Normal, bytes).is_ok();
    let _ = DONE.set(ok);
    if ok {
        Ok(())
    } else {
        Err(PlotError::InvalidFont)
    }
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;
type DrawResult = Result<(), Box<dyn std::error::Error>>;

fn render(
    path: &Path,
    (w, h): (u32, u32),
    draw: impl FnOnce(&Area<'_>) -> DrawResult,
) -> Result<(), PlotError> {
    let mut buf = vec![0u8; w as usize * h as usize * 3];
    let file = path.display().to_string();
    let drawn = {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE)
            .map_err(|e| e.to_string())
            .and_then(|_| draw(&root).map_err(|e| e.to_string()))
            .and_then(|_| root.present().map_err(|e| e.to_string()))
    };
    drawn.map_err(|reason| PlotError::Draw { file, reason })?;
    let image = image::RgbImage::from_raw(w, h, buf).ok_or_else(|| PlotError::Write {
        path: path.to_path_buf(),
        reason: "buffer size does not match the image".into(),
    })?;
    image.save(path).map_err(|e| PlotError::Write {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}

fn histograms(root: &Area<'_>, stages: &[StageStats]) -> DrawResult {
    let root = root.titled(
        "DINOBot-rs latency per stage (ms)",
        (FONT, 30).into_font().color(&BLACK),
    )?;
    let stages: Vec<&StageStats> = stages.iter().filter(|s| s.shown()).collect();
    let cols = 4;
    let rows = stages.len().div_ceil(cols);
    for (area, stage) in root.split_evenly((rows, cols)).iter().zip(stages) {
        histogram(area, stage)?;
    }
    Ok(())
}

/// Equal-width bins over [0, max]; returns (bin width, counts).
fn bin(values: &[f64]) -> (f64, Vec<u32>) {
    let max = values.iter().copied().fold(0.0_f64, f64::max);
    let width = if max > 0.0 { max / BINS as f64 } else { 1.0 };
    let mut counts = vec![0u32; BINS];
    for &v in values {
        let i = ((v / width) as usize).min(BINS - 1);
        counts[i] += 1;
    }
    (width, counts)
}

fn histogram(area: &Area<'_>, s: &StageStats) -> DrawResult {
    let area = area.margin(8, 8, 8, 8);
    if s.values_ms.is_empty() {
        let note = if s.key.contains("control") || s.key == "end_to_end" {
            "not stamped by control (0 samples)"
        } else {
            "no samples"
        };
        area.draw(&Text::new(s.label.clone(), (10, 10), (FONT, 20)))?;
        area.draw(&Text::new(
            note,
            (10, 50),
            (FONT, 18).into_font().color(&RED),
        ))?;
        return Ok(());
    }
    let (width, counts) = bin(&s.values_ms);
    let top = counts.iter().copied().max().unwrap_or(1).max(1);
    let caption = format!(
        "{}\nn={} p50 {:.2} p99 {:.2} max {:.2}",
        s.label,
        s.count,
        s.p50_ms.unwrap_or(0.0),
        s.p99_ms.unwrap_or(0.0),
        s.max_ms.unwrap_or(0.0)
    );
    let mut lines = caption.lines();
    let mut chart = ChartBuilder::on(&area)
        .caption(lines.next().unwrap_or(""), (FONT, 18))
        .x_label_area_size(36)
        .y_label_area_size(48)
        .build_cartesian_2d(0.0..width * BINS as f64, 0u32..top + top / 10 + 1)?;
    chart
        .configure_mesh()
        .x_desc("ms")
        .y_desc("count")
        .x_labels(5)
        .y_labels(5)
        .label_style((FONT, 13))
        .axis_desc_style((FONT, 14))
        .draw()?;
    chart.draw_series(counts.iter().enumerate().map(|(i, &c)| {
        let x0 = i as f64 * width;
        Rectangle::new([(x0, 0), (x0 + width, c)], BLUE.mix(0.6).filled())
    }))?;
    if let Some(sub) = lines.next() {
        chart.draw_series(std::iter::once(Text::new(
            sub.to_string(),
            (width * BINS as f64 * 0.25, top + top / 10 + 1),
            (FONT, 14),
        )))?;
    }
    Ok(())
}

fn timeline(root: &Area<'_>, a: &Analysis) -> DrawResult {
    let h = root.dim_in_pixel().1;
    let (upper, rest) = root.split_vertically(h * 9 / 20);
    let (middle, lower) = rest.split_vertically(h * 5 / 20);
    latency_timeline(&upper.margin(10, 10, 20, 20), a)?;
    rate_timeline(&middle.margin(10, 10, 20, 20), a)?;
    control_timeline(&lower.margin(10, 10, 20, 20), a)
}

/// Missed deadlines over the whole session, baseline included (negative time), with the
/// moment the recorder attached marked: a step there would be the recorder's cost.
fn control_timeline(area: &Area<'_>, a: &Analysis) -> DrawResult {
    let Some(c) = &a.control else {
        area.draw(&Text::new(
            "control loop: no heartbeat with timing seen",
            (10, 10),
            (FONT, 20),
        ))?;
        return Ok(());
    };
    let first = c.timeline.first().map_or(0, |p| p.missed_deadlines);
    let points: Vec<(f64, f64)> = c
        .timeline
        .iter()
        .map(|p| {
            (
                p.t_s - a.baseline_s,
                p.missed_deadlines.saturating_sub(first) as f64,
            )
        })
        .collect();
    let y_max = points.iter().map(|p| p.1).fold(1.0_f64, f64::max) * 1.2;
    let mut chart = ChartBuilder::on(area)
        .caption(
            "control loop: missed deadlines since the baseline began (recorder attaches at 0)",
            (FONT, 22),
        )
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(-a.baseline_s.max(0.1)..a.attached_s.max(1.0), 0.0..y_max)?;
    chart
        .configure_mesh()
        .x_desc("seconds since the recorder attached")
        .y_desc("missed")
        .label_style((FONT, 15))
        .axis_desc_style((FONT, 16))
        .draw()?;
    chart.draw_series(std::iter::once(PathElement::new(
        vec![(0.0, 0.0), (0.0, y_max)],
        BLACK.stroke_width(2),
    )))?;
    chart.draw_series(LineSeries::new(points, MAGENTA.stroke_width(2)))?;
    Ok(())
}

fn latency_timeline(area: &Area<'_>, a: &Analysis) -> DrawResult {
    let t_max = a.attached_s.max(1.0);
    let y_max = a
        .end_to_end_timeline
        .iter()
        .chain(&a.estimate_timeline)
        .map(|p| p.1)
        .fold(1.0_f64, f64::max)
        * 1.1;
    let title = if a.end_to_end_timeline.is_empty() {
        "latency over the session (control did not stamp commands: capture -> estimate only)"
    } else {
        "latency over the session"
    };
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FONT, 24))
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t_max, 0.0..y_max)?;
    chart
        .configure_mesh()
        .x_desc("seconds since the recorder attached (at capture)")
        .y_desc("latency, ms")
        .label_style((FONT, 15))
        .axis_desc_style((FONT, 16))
        .draw()?;
    chart
        .draw_series(
            a.estimate_timeline
                .iter()
                .map(|&(t, v)| Circle::new((t, v), 3, GREEN.mix(0.7).filled())),
        )?
        .label("capture -> estimate published")
        .legend(|(x, y)| Circle::new((x + 10, y), 4, GREEN.filled()));
    if !a.end_to_end_timeline.is_empty() {
        chart
            .draw_series(LineSeries::new(a.end_to_end_timeline.iter().copied(), RED).point_size(3))?
            .label("end-to-end capture -> command")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font((FONT, 16))
        .position(SeriesLabelPosition::UpperRight)
        .draw()?;
    Ok(())
}

fn rate_timeline(area: &Area<'_>, a: &Analysis) -> DrawResult {
    let t_max = a.attached_s.max(1.0);
    let y_max = a.rate_timeline.iter().map(|p| p.1).fold(1.0_f64, f64::max) * 1.2;
    let mut chart = ChartBuilder::on(area)
        .caption("perception rate (estimates per second)", (FONT, 24))
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t_max, 0.0..y_max)?;
    chart
        .configure_mesh()
        .x_desc("seconds since the recorder attached")
        .y_desc("Hz")
        .label_style((FONT, 15))
        .axis_desc_style((FONT, 16))
        .draw()?;
    chart.draw_series(a.rate_timeline.iter().map(|&(t, hz)| {
        Rectangle::new([(t + 0.05, 0.0), (t + 0.95, hz)], BLUE.mix(0.5).filled())
    }))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bins_cover_every_value_including_the_largest() {
        let values = [0.0, 0.5, 1.0, 2.0, 4.0];
        let (width, counts) = bin(&values);
        assert!((width - 0.1).abs() < 1e-12);
        assert_eq!(counts.iter().sum::<u32>(), 5);
        assert_eq!(counts[BINS - 1], 1);
        assert_eq!(counts[0], 1);
    }
}
