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
        line(&mut chart, i, &name, curve).map_err(|e| fail(&e))?;
    }
    legend(&mut chart).map_err(|e| fail(&e))?;
    root.present().map_err(|e| fail(&e))
}

type Chart<'a, 'b, X, Y> = ChartContext<'a, SVGBackend<'b>, Cartesian2d<X, Y>>;
/// What drawing to an SVG fails with.
type PlotError = DrawingAreaErrorKind<std::io::Error>;

/// Line `i` of a chart (its colour the palette's `i`th), in the legend as `name`.
fn line<X, Y>(
    chart: &mut Chart<'_, '_, X, Y>,
    i: usize,
    name: &str,
    points: Vec<(f64, f64)>,
) -> Result<(), PlotError>
where
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    let colour = Palette99::pick(i).to_rgba();
    chart
        .draw_series(LineSeries::new(points, colour.stroke_width(2)))?
        .label(name)
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2)));
    Ok(())
}

/// The legend, top left.
fn legend<'a, X, Y>(chart: &mut Chart<'a, 'a, X, Y>) -> Result<(), PlotError>
where
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
}

/// A figure of panels, one per sweep (`scripts/control-path-sweep` writes
/// it; `guidance plot-sweep` draws it).
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepPlot {
    pub title: String,
    pub panels: Vec<SweepPanel>,
}

/// One sweep: what it varies (x) against µs (y, log scale).
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepPanel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    /// The x axis in decades (a rate from 10 Hz to 5 kHz).
    pub log_x: bool,
    pub series: Vec<SweepSeries>,
}

/// A line of a panel: `(x, y)` points, in the order drawn.
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepSeries {
    pub name: String,
    pub points: Vec<[f64; 2]>,
}

impl SweepSeries {
    /// The points a log-scale plot can draw: a missing figure (NaN) or one
    /// at or below zero is left out, the x taken as log10 with `log_x`.
    fn drawable(&self, log_x: bool) -> Vec<(f64, f64)> {
        self.points
            .iter()
            .filter(|[x, y]| x.is_finite() && y.is_finite() && *y > 0.0 && (!log_x || *x > 0.0))
            .map(|&[x, y]| (if log_x { x.log10() } else { x }, y))
            .collect()
    }
}

/// Draws `plot` to an SVG file at `path`: the panels two across.
pub fn sweep_plot(path: &Path, plot: &SweepPlot) -> Result<(), String> {
    let fail = |e: &dyn std::fmt::Display| format!("plot {}: {e}", path.display());
    let rows = plot.panels.len().div_ceil(2).max(1);
    let root = SVGBackend::new(path, (1400, 520 * rows as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| fail(&e))?;
    let root = root
        .titled(&plot.title, ("sans-serif", 22))
        .map_err(|e| fail(&e))?;
    for (area, panel) in root.split_evenly((rows, 2)).iter().zip(&plot.panels) {
        sweep_panel(area, panel).map_err(|e| fail(&e))?;
    }
    root.present().map_err(|e| fail(&e))
}

type Area<'a> = DrawingArea<SVGBackend<'a>, plotters::coord::Shift>;

fn sweep_panel(area: &Area<'_>, panel: &SweepPanel) -> Result<(), String> {
    let lines: Vec<(&str, Vec<(f64, f64)>)> = panel
        .series
        .iter()
        .map(|s| (s.name.as_str(), s.drawable(panel.log_x)))
        .filter(|(_, points)| !points.is_empty())
        .collect();
    let all = || lines.iter().flat_map(|(_, p)| p.iter());
    let (x_min, x_max) = all().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
        (lo.min(p.0), hi.max(p.0))
    });
    let (y_min, y_max) = all().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
        (lo.min(p.1), hi.max(p.1))
    });
    if !x_min.is_finite() {
        return Err(format!("panel `{}`: no point to draw", panel.title));
    }
    let pad = ((x_max - x_min) * 0.05).max(0.1);
    let e = |e: &dyn std::fmt::Display| format!("panel `{}`: {e}", panel.title);
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(
            (x_min - pad)..(x_max + pad),
            (y_min / 1.5..y_max * 1.5).log_scale(),
        )
        .map_err(|x| e(&x))?;
    let log_x = panel.log_x;
    chart
        .configure_mesh()
        .x_desc(panel.x_label.as_str())
        .y_desc(panel.y_label.as_str())
        // Whole numbers only (a count of clients, markers), and with
        // `log_x` the powers of ten.
        .x_label_formatter(&|x| match (x - x.round()).abs() < 1e-6 {
            false => String::new(),
            true if log_x => format!("{:.0}", 10f64.powf(x.round())),
            true => format!("{x:.0}"),
        })
        .y_label_formatter(&|y| format!("{y:.0}"))
        .draw()
        .map_err(|x| e(&x))?;
    for (i, (name, points)) in lines.into_iter().enumerate() {
        line(&mut chart, i, name, points.clone()).map_err(|x| e(&x))?;
        let colour = Palette99::pick(i).to_rgba();
        chart
            .draw_series(
                points
                    .into_iter()
                    .map(|p| Circle::new(p, 3, colour.filled())),
            )
            .map_err(|x| e(&x))?;
    }
    legend(&mut chart).map_err(|x| e(&x))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sweep_draws_every_panel_and_leaves_out_what_a_log_scale_cannot_show() {
        let plot: SweepPlot = serde_json::from_str(
            r#"{"title": "t", "panels": [
                {"title": "tracking rate", "x_label": "Hz", "y_label": "µs", "log_x": true,
                 "series": [{"name": "p50", "points": [[10, 40.5], [5000, 14.0]]},
                            {"name": "not positive", "points": [[10, -1]]}]},
                {"title": "viewers", "x_label": "clients", "y_label": "µs", "log_x": false,
                 "series": [{"name": "p99", "points": [[0, 50], [16, 0], [4, 61]]}]}]}"#,
        )
        .unwrap();
        assert_eq!(
            plot.panels[0].series[0].drawable(true),
            [(1.0, 40.5), (5000f64.log10(), 14.0)]
        );
        assert!(plot.panels[0].series[1].drawable(true).is_empty());
        assert_eq!(
            plot.panels[1].series[0].drawable(false),
            [(0.0, 50.0), (4.0, 61.0)]
        );
        let dir = tempfile::tempdir().unwrap();
        let svg = dir.path().join("sweep.svg");
        sweep_plot(&svg, &plot).unwrap();
        let text = std::fs::read_to_string(&svg).unwrap();
        for label in [
            "tracking rate",
            "viewers",
            "p50",
            "p99",
            "\n1000\n",
            "\n4\n",
        ] {
            assert!(text.contains(label), "{label} not drawn");
        }
        assert!(
            !text.contains("not positive"),
            "a series with nothing to draw has no legend"
        );
    }

    #[test]
    fn a_panel_with_nothing_to_draw_is_named() {
        let plot = SweepPlot {
            title: "t".into(),
            panels: vec![SweepPanel {
                title: "markers".into(),
                x_label: "n".into(),
                y_label: "µs".into(),
                log_x: false,
                series: vec![SweepSeries {
                    name: "p50".into(),
                    points: vec![[3.0, f64::NAN]],
                }],
            }],
        };
        let dir = tempfile::tempdir().unwrap();
        let err = sweep_plot(&dir.path().join("x.svg"), &plot).unwrap_err();
        assert!(err.contains("panel `markers`: no point to draw"), "{err}");
    }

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
