//! The usual HdrHistogram percentile plot, as SVG: latency against
//! percentile, the percentile axis stretched as log 1/(1−p) so the tail
//! (99 %, 99.9 %, 99.99 %) gets as much room as the median.

use std::path::Path;

use plotters::prelude::*;
use shared_types::stats::Latency;

/// Percentile steps per decade of 1/(1−p).
const STEPS_PER_DECADE: u32 = 20;

/// Points (1/(1−p), µs) of `latency`, up to the percentile its count supports.
pub fn percentile_curve(latency: &Latency) -> Vec<(f64, f64)> {
    let count = latency.count() as f64;
    if count < 1.0 {
        return Vec::new();
    }
    (0..)
        .map(|k| 10f64.powf(f64::from(k) / f64::from(STEPS_PER_DECADE)))
        .take_while(|&x| x <= count.max(1.0) && x <= 1e6)
        .map(|x| {
            let p = 1.0 - 1.0 / x;
            (x, (latency.quantile(p) as f64 / 1e3).max(0.1))
        })
        .collect()
}

fn percent_label(x: f64) -> String {
    let p = 100.0 * (1.0 - 1.0 / x);
    if p < 1.0 {
        "0%".into()
    } else {
        let decimals = ((x.log10().round() as i32) - 2).max(0) as usize;
        format!("{p:.decimals$}%")
    }
}

/// Plots one curve per `(name, histogram)` to an SVG file at `path`.
pub fn percentile_plot(
    path: &Path,
    title: &str,
    curves: &[(String, &Latency)],
) -> Result<(), String> {
    let data: Vec<(String, Vec<(f64, f64)>)> = curves
        .iter()
        .map(|(name, h)| (name.clone(), percentile_curve(h)))
        .filter(|(_, c)| !c.is_empty())
        .collect();
    let x_max = data
        .iter()
        .flat_map(|(_, c)| c.last().map(|p| p.0))
        .fold(100.0f64, f64::max);
    let (y_min, y_max) = data
        .iter()
        .flat_map(|(_, c)| c.iter().map(|p| p.1))
        .fold((f64::INFINITY, 1.0f64), |(lo, hi), y| {
            (lo.min(y), hi.max(y))
        });
    let y_min = if y_min.is_finite() { y_min / 1.5 } else { 0.1 };
    let fail = |e: &dyn std::fmt::Display| format!("plot {}: {e}", path.display());
    let root = SVGBackend::new(path, (1100, 650)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| fail(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d((1f64..x_max).log_scale(), (y_min..y_max * 1.5).log_scale())
        .map_err(|e| fail(&e))?;
    chart
        .configure_mesh()
        .x_desc("percentile")
        .y_desc("latency (µs)")
        .x_label_formatter(&|x| percent_label(*x))
        .y_label_formatter(&|y| format!("{y:.0}"))
        .draw()
        .map_err(|e| fail(&e))?;
    for (i, (name, curve)) in data.into_iter().enumerate() {
        let colour = Palette99::pick(i).to_rgba();
        chart
            .draw_series(LineSeries::new(curve, colour.stroke_width(2)))
            .map_err(|e| fail(&e))?
            .label(name)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(|e| fail(&e))?;
    root.present().map_err(|e| fail(&e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn curve_climbs_to_the_tail_the_count_supports() {
        let mut h = Latency::default();
        for v in 1..=10_000u64 {
            h.record(v * 1000);
        }
        let curve = percentile_curve(&h);
        assert!((curve[0].0 - 1.0).abs() < 1e-12);
        // 10 000 values support 1/(1−p) up to 10⁴ (p = 99.99 %).
        assert!((curve.last().unwrap().0 - 1e4).abs() < 1e-6);
        assert!(curve.windows(2).all(|w| w[1].1 >= w[0].1));
        // The median of 1…10 000 µs.
        let near_median = curve
            .iter()
            .min_by(|a, b| (a.0 - 2.0).abs().total_cmp(&(b.0 - 2.0).abs()))
            .unwrap();
        let expected = 10_000.0 * (1.0 - 1.0 / near_median.0);
        assert!(
            (near_median.1 - expected).abs() < 0.01 * expected,
            "{near_median:?}"
        );
    }

    #[test]
    fn labels_read_as_percentiles() {
        assert_eq!(percent_label(1.0), "0%");
        assert_eq!(percent_label(2.0), "50%");
        assert_eq!(percent_label(100.0), "99%");
        assert_eq!(percent_label(1000.0), "99.9%");
        assert_eq!(percent_label(1e4), "99.99%");
    }
}
