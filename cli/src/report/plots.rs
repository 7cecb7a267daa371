//! The report's plots, drawn with plotters as SVG (the browser renders the text), and `hugs distill
//! eval`'s: SVG and a PNG of the precision-recall curve. Text is measured (and in a PNG drawn) with
//! the bundled DejaVu Sans (`cli/assets/`, its licence beside it): no machine needs font files.

use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::element::DashedPathElement;
use plotters::prelude::*;

use hugs_schemas::{ContactMode, Real};

use super::page::{OUTCOMES, RunFigures, axes};

type Area<'a> = DrawingArea<SVGBackend<'a>, Shift>;

/// One colour per run, in command-line order.
const RUN_COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(140, 86, 75),
];

/// One colour per outcome ([`OUTCOMES`]).
const OUTCOME_COLORS: [RGBColor; OUTCOMES.len()] = [
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(255, 127, 14),
    RGBColor(31, 119, 180),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
    RGBColor(200, 200, 200),
];

fn run_color(i: usize) -> RGBColor {
    RUN_COLORS[i % RUN_COLORS.len()]
}

/// `c` blended a third of the way from white.
fn light(c: RGBColor) -> RGBColor {
    let f = |v: u8| 255 - ((255 - v as u32) * 35 / 100) as u8;
    RGBColor(f(c.0), f(c.1), f(c.2))
}

/// The heading and the one-line explanation of a plot file.
pub fn caption(name: &str) -> (&'static str, &'static str) {
    match name {
        "budget.svg" => (
            "Budget and validated grasps per scene (Fig. 3a)",
            "Per contact mode: the attempts the prior allotted per scene (solid) and the validated grasps per \
             scene (dashed), by the scale bin's half-diagonal.",
        ),
        "success.svg" => (
            "Success rate per scale bin (Fig. 3b)",
            "Per contact mode: validated grasps / attempts, by half-diagonal.",
        ),
        "diversity.svg" => (
            "Pose diversity (Fig. 3c)",
            "Per contact mode: the explained-variance ratio of the first principal component of each scene's \
             validated wrist poses and joints, averaged over the scenes with two or more (lower is more diverse).",
        ),
        "converged.svg" => (
            "Converged and validated per mode",
            "Share of attempts whose optimizer met its thresholds (light) and that passed the lift test (solid).",
        ),
        "throughput.svg" => (
            "Throughput over the run",
            "Attempts and validated grasps committed against minutes since the run was created.",
        ),
        _ => (
            "Outcomes per mode and scale bin",
            "Share of attempts by outcome: validated, each lift-test failure reason, or not lift-tested.",
        ),
    }
}

/// Every plot of the report, as (file name, SVG text).
pub fn draw_all(runs: &[RunFigures]) -> anyhow::Result<Vec<(String, String)>> {
    let (modes, bins) = axes(runs);
    let mut out = vec![
        ("budget.svg".to_string(), budget(runs, &modes, &bins)?),
        ("success.svg".to_string(), per_bin(runs, &modes, &bins, "success (%)", 100.0, success)?),
        (
            "diversity.svg".to_string(),
            per_bin(runs, &modes, &bins, "PC1 explained variance", 1.0, diversity)?,
        ),
    ];
    for (i, run) in runs.iter().enumerate() {
        out.push((format!("outcomes-{i}.svg"), outcomes(run, &modes, &bins)?));
    }
    out.push(("converged.svg".to_string(), converged(runs, &modes)?));
    out.push(("throughput.svg".to_string(), throughput(runs)?));
    Ok(out)
}

/// Registers the bundled font as plotters' `sans-serif`, once.
fn fonts() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The bundled file is a valid font: registration cannot fail.
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            include_bytes!("../../assets/DejaVuSans.ttf"),
        );
    });
}

/// Draws on a white SVG canvas of `size` pixels.
fn svg(size: (u32, u32), draw: impl FnOnce(&Area) -> anyhow::Result<()>) -> anyhow::Result<String> {
    fonts();
    let mut text = String::new();
    {
        let root = SVGBackend::with_string(&mut text, size).into_drawing_area();
        root.fill(&WHITE)?;
        draw(&root)?;
        root.present()?;
    }
    Ok(text)
}

/// The canvas split into one panel per mode, two per row.
fn panels<'a>(root: &Area<'a>, n: usize) -> Vec<Area<'a>> {
    let cols = n.clamp(1, 2);
    root.split_evenly((n.div_ceil(cols), cols))
}

fn panel_size(n: usize) -> (u32, u32) {
    (1000, 340 * n.div_ceil(2).max(1) as u32)
}

fn bin_cm(bin: i64) -> Real {
    bin as Real / 1e4
}

fn x_range(bins: &[i64]) -> std::ops::Range<Real> {
    0.0..bins.last().map_or(1.0, |b| bin_cm(*b) * 1.06)
}

/// A chart of two real axes on any backend.
type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// The chart's series labels in a framed box at `position`.
fn legend<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    position: SeriesLabelPosition,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.3))
        .position(position)
        .draw()?;
    Ok(())
}

/// The label of a categorical axis at `x`: `labels[i]` where `x` is the integer `i`, else none
/// (the axis is real, its categories at 0, 1, …).
fn category(labels: &[String], x: Real) -> String {
    let i = x.round();
    if (x - i).abs() < 0.01 && i >= 0.0 {
        labels.get(i as usize).cloned().unwrap_or_default()
    } else {
        String::new()
    }
}

/// A line of a panel.
struct Line {
    label: String,
    color: RGBColor,
    dashed: bool,
    points: Vec<(Real, Real)>,
}

/// Panels of lines against the half-diagonal, one per mode, with a legend in the first.
fn line_panels(
    root: &Area,
    modes: &[ContactMode],
    bins: &[i64],
    y_desc: &str,
    y_max: Real,
    lines: impl Fn(ContactMode) -> Vec<Line>,
) -> anyhow::Result<()> {
    for (k, (area, &mode)) in panels(root, modes.len()).iter().zip(modes).enumerate() {
        let mut chart = ChartBuilder::on(area)
            .caption(mode.name(), ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(36)
            .y_label_area_size(52)
            .build_cartesian_2d(x_range(bins), 0.0..y_max)?;
        chart.configure_mesh().x_desc("half-diagonal (cm)").y_desc(y_desc).light_line_style(WHITE).draw()?;
        for line in lines(mode) {
            let color = line.color;
            let style = color.stroke_width(2);
            let series = if line.dashed {
                chart.draw_series(DashedLineSeries::new(line.points.clone(), 6, 4, style))?
            } else {
                chart.draw_series(LineSeries::new(line.points.clone(), style))?
            };
            if k == 0 && line.dashed {
                series.label(line.label.clone()).legend(move |(x, y)| {
                    DashedPathElement::new(vec![(x, y), (x + 24, y)], 6, 4, color.stroke_width(2))
                });
            } else if k == 0 {
                series
                    .label(line.label.clone())
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], color.stroke_width(2)));
            }
            chart.draw_series(line.points.iter().map(|p| Circle::new(*p, 3, color.filled())))?;
        }
        if k == 0 {
            legend(&mut chart, SeriesLabelPosition::UpperRight)?;
        }
    }
    Ok(())
}

/// Fig. 3a: budget and validated grasps per scene.
fn budget(runs: &[RunFigures], modes: &[ContactMode], bins: &[i64]) -> anyhow::Result<String> {
    let per_scene = |run: &RunFigures, mode, f: fn(&hugs_schemas::StatsRow) -> u64| -> Vec<(Real, Real)> {
        bins.iter()
            .filter_map(|&b| {
                let c = run.cell(mode, b)?;
                let n = run.scenes_in(b);
                (n > 0).then(|| (bin_cm(b), f(c) as Real / n as Real))
            })
            .collect()
    };
    let mut y_max: Real = 1.0;
    for run in runs {
        for &m in modes {
            for (_, y) in per_scene(run, m, |c| c.budget) {
                y_max = y_max.max(y);
            }
        }
    }
    svg(panel_size(modes.len()), |root| {
        line_panels(root, modes, bins, "per scene", y_max * 1.1, |mode| {
            let mut lines = Vec::new();
            for (i, run) in runs.iter().enumerate() {
                lines.push(Line {
                    label: format!("{} budget", run.label),
                    color: run_color(i),
                    dashed: false,
                    points: per_scene(run, mode, |c| c.budget),
                });
                lines.push(Line {
                    label: format!("{} validated", run.label),
                    color: run_color(i),
                    dashed: true,
                    points: per_scene(run, mode, |c| c.validated),
                });
            }
            lines
        })
    })
}

fn success(run: &RunFigures, mode: ContactMode, bin: i64) -> Option<Real> {
    let c = run.cell(mode, bin)?;
    (c.attempts > 0).then(|| 100.0 * c.validated as Real / c.attempts as Real)
}

fn diversity(run: &RunFigures, mode: ContactMode, bin: i64) -> Option<Real> {
    run.cell(mode, bin)?.pose_diversity
}

/// Fig. 3b / 3c: one value per (mode, bin), one line per run.
fn per_bin(
    runs: &[RunFigures],
    modes: &[ContactMode],
    bins: &[i64],
    y_desc: &str,
    y_max: Real,
    value: fn(&RunFigures, ContactMode, i64) -> Option<Real>,
) -> anyhow::Result<String> {
    svg(panel_size(modes.len()), |root| {
        line_panels(root, modes, bins, y_desc, y_max * 1.05, |mode| {
            runs.iter()
                .enumerate()
                .map(|(i, run)| Line {
                    label: run.label.clone(),
                    color: run_color(i),
                    dashed: false,
                    points: bins.iter().filter_map(|&b| Some((bin_cm(b), value(run, mode, b)?))).collect(),
                })
                .collect()
        })
    })
}

/// A legend drawn by hand at the right of a canvas: a swatch and a name per entry.
fn side_legend(area: &Area, entries: &[(String, RGBColor)]) -> anyhow::Result<()> {
    for (i, (name, color)) in entries.iter().enumerate() {
        let y = 30 + 22 * i as i32;
        area.draw(&Rectangle::new([(8, y - 7), (22, y + 7)], color.filled()))?;
        area.draw(&Text::new(name.clone(), (28, y - 7), ("sans-serif", 14)))?;
    }
    Ok(())
}

/// Outcomes of one run: per mode, a stacked bar per scale bin.
fn outcomes(run: &RunFigures, modes: &[ContactMode], bins: &[i64]) -> anyhow::Result<String> {
    let n = bins.len();
    let (w, h) = panel_size(modes.len());
    svg((w + 200, h), |root| {
        let (left, right) = root.split_horizontally(w);
        for (area, &mode) in panels(&left, modes.len()).iter().zip(modes) {
            let mut chart = ChartBuilder::on(area)
                .caption(format!("{}: {}", run.label, mode.name()), ("sans-serif", 18))
                .margin(10)
                .x_label_area_size(36)
                .y_label_area_size(52)
                .build_cartesian_2d(-0.5..(n as Real - 0.5), 0.0..100.0)?;
            let labels: Vec<String> = bins.iter().map(|b| format!("{:.0}", bin_cm(*b))).collect();
            chart
                .configure_mesh()
                .x_labels(n)
                .x_label_formatter(&|x| category(&labels, *x))
                .x_desc("half-diagonal (cm)")
                .y_desc("attempts (%)")
                .light_line_style(WHITE)
                .draw()?;
            for (i, &b) in bins.iter().enumerate() {
                let Some(counts) = run.outcomes.get(&(mode, b)) else { continue };
                let total: u64 = counts.iter().sum();
                if total == 0 {
                    continue;
                }
                let x = i as Real;
                let mut y0 = 0.0;
                for (k, &c) in counts.iter().enumerate() {
                    let y1 = y0 + 100.0 * c as Real / total as Real;
                    if c > 0 {
                        chart.draw_series(std::iter::once(Rectangle::new(
                            [(x - 0.38, y0), (x + 0.38, y1)],
                            OUTCOME_COLORS[k].filled(),
                        )))?;
                    }
                    y0 = y1;
                }
            }
        }
        let seen: Vec<(String, RGBColor)> = OUTCOMES
            .iter()
            .enumerate()
            .filter(|(k, _)| run.outcomes.values().any(|c| c[*k] > 0))
            .map(|(k, o)| (o.to_string(), OUTCOME_COLORS[k]))
            .collect();
        side_legend(&right, &seen)
    })
}

/// Converged and validated shares per mode, one pair of bars per run.
fn converged(runs: &[RunFigures], modes: &[ContactMode]) -> anyhow::Result<String> {
    svg((1200, 420), |root| {
        let (left, right) = root.split_horizontally(1000);
        let m = modes.len();
        let mut chart = ChartBuilder::on(&left)
            .margin(14)
            .x_label_area_size(36)
            .y_label_area_size(52)
            .build_cartesian_2d(-0.5..(m as Real - 0.5), 0.0..100.0)?;
        let names: Vec<String> = modes.iter().map(|m| m.name().to_string()).collect();
        chart
            .configure_mesh()
            .x_labels(m)
            .x_label_formatter(&|x| category(&names, *x))
            .y_desc("attempts (%)")
            .light_line_style(WHITE)
            .draw()?;
        let width = 0.8 / runs.len().max(1) as Real;
        for (j, &mode) in modes.iter().enumerate() {
            for (i, run) in runs.iter().enumerate() {
                let Some((a, c, v)) = run.per_mode(mode) else { continue };
                if a == 0 {
                    continue;
                }
                let x0 = j as Real - 0.4 + width * i as Real;
                let color = run_color(i);
                let bar = |share: u64| 100.0 * share as Real / a as Real;
                chart.draw_series([
                    Rectangle::new([(x0, 0.0), (x0 + width * 0.45, bar(c))], light(color).filled()),
                    Rectangle::new([(x0 + width * 0.45, 0.0), (x0 + width * 0.9, bar(v))], color.filled()),
                ])?;
            }
        }
        let mut entries = Vec::new();
        for (i, run) in runs.iter().enumerate() {
            entries.push((format!("{} converged", run.label), light(run_color(i))));
            entries.push((format!("{} validated", run.label), run_color(i)));
        }
        side_legend(&right, &entries)
    })
}

/// Attempts and validated grasps committed over time, one line per run.
fn throughput(runs: &[RunFigures]) -> anyhow::Result<String> {
    let t_max = runs.iter().filter_map(|r| r.timeline.last().map(|t| t.0)).fold(0.0, Real::max).max(0.01);
    svg((1000, 380), |root| {
        let halves = root.split_evenly((1, 2));
        for (k, area) in halves.iter().enumerate() {
            let pick = |t: &(Real, u64, u64)| if k == 0 { t.1 } else { t.2 } as Real;
            let y_max = runs.iter().flat_map(|r| r.timeline.iter().map(pick)).fold(1.0, Real::max);
            let mut chart = ChartBuilder::on(area)
                .caption(if k == 0 { "attempts" } else { "validated grasps" }, ("sans-serif", 18))
                .margin(10)
                .x_label_area_size(36)
                .y_label_area_size(60)
                .build_cartesian_2d(0.0..t_max * 1.05, 0.0..y_max * 1.1)?;
            chart.configure_mesh().x_desc("minutes").y_desc("committed").light_line_style(WHITE).draw()?;
            for (i, run) in runs.iter().enumerate() {
                let color = run_color(i);
                let mut points = vec![(0.0, 0.0)];
                points.extend(run.timeline.iter().map(|t| (t.0, pick(t))));
                let series = chart.draw_series(LineSeries::new(points, color.stroke_width(2)))?;
                if k == 0 {
                    let label = if run.timeline.is_empty() {
                        format!("{} (its ledger has no commit times)", run.label)
                    } else {
                        run.label.clone()
                    };
                    series.label(label).legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                    });
                }
            }
            if k == 0 {
                legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
            }
        }
        Ok(())
    })
}

/// `hugs distill eval`'s availability precision-recall curve (recall on x), with the point at the
/// evaluation's threshold marked and labelled, on any backend.
fn draw_precision_recall<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    points: &[(Real, Real)],
    mark: (Real, Real),
    threshold: Real,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let mut chart = ChartBuilder::on(root)
        .caption("Contact-mode availability on held-out scenes", ("sans-serif", 18))
        .margin(14)
        .x_label_area_size(40)
        .y_label_area_size(52)
        .build_cartesian_2d(0.0..1.02, 0.0..1.02)?;
    chart.configure_mesh().x_desc("recall").y_desc("precision").light_line_style(WHITE).draw()?;
    let color = run_color(0);
    chart
        .draw_series(LineSeries::new(points.to_vec(), color.stroke_width(2)))?
        .label("thresholds 0 to 1")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], color.stroke_width(2)));
    let red = run_color(1);
    chart
        .draw_series(std::iter::once(Circle::new(mark, 6, red.filled())))?
        .label(format!("threshold {threshold}: P {:.2}, R {:.2}", mark.1, mark.0))
        .legend(move |(x, y)| Circle::new((x + 12, y), 5, red.filled()));
    legend(&mut chart, SeriesLabelPosition::LowerLeft)
}

/// The precision-recall curve as SVG.
pub fn precision_recall(
    points: &[(Real, Real)],
    mark: (Real, Real),
    threshold: Real,
) -> anyhow::Result<String> {
    svg((640, 520), |root| draw_precision_recall(root, points, mark, threshold))
}

/// The precision-recall curve as a PNG file.
pub fn precision_recall_png(
    points: &[(Real, Real)],
    mark: (Real, Real),
    threshold: Real,
) -> anyhow::Result<Vec<u8>> {
    fonts();
    let (w, h) = (640u32, 520u32);
    let mut rgb = vec![0u8; 3 * (w * h) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        draw_precision_recall(&root, points, mark, threshold)?;
        root.present()?;
    }
    png_rgb(&rgb, w, h)
}

/// An 8-bit RGB image (rows top to bottom) as a PNG file: the signature, IHDR, one IDAT of
/// the zlib-compressed rows (each with filter type 0) and IEND, every chunk with its CRC-32.
fn png_rgb(rgb: &[u8], w: u32, h: u32) -> anyhow::Result<Vec<u8>> {
    use std::io::Write as _;
    anyhow::ensure!(rgb.len() == 3 * (w * h) as usize, "an RGB image of {w} × {h} needs {} bytes", 3 * w * h);
    let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
    for row in rgb.chunks(3 * w as usize) {
        z.write_all(&[0])?;
        z.write_all(row)?;
    }
    let idat = z.finish()?;
    let mut out = vec![137, 80, 78, 71, 13, 10, 26, 10];
    let mut chunk = |kind: &[u8; 4], data: &[u8]| {
        out.extend_from_slice(&(data.len() as u32).to_be_bytes());
        let mut crc = crc32fast::Hasher::new();
        crc.update(kind);
        crc.update(data);
        out.extend_from_slice(kind);
        out.extend_from_slice(data);
        out.extend_from_slice(&crc.finalize().to_be_bytes());
    };
    let mut ihdr = Vec::with_capacity(13);
    ihdr.extend_from_slice(&w.to_be_bytes());
    ihdr.extend_from_slice(&h.to_be_bytes());
    ihdr.extend_from_slice(&[8, 2, 0, 0, 0]);
    chunk(b"IHDR", &ihdr);
    chunk(b"IDAT", &idat);
    chunk(b"IEND", &[]);
    Ok(out)
}

/// `hugs distill eval`'s lift-test success of sampled grasps: a panel per mode, success (%)
/// against the half-diagonal.
pub fn sampled_success(
    modes: &[ContactMode],
    bins: &[i64],
    rate: impl Fn(ContactMode, i64) -> Option<Real>,
) -> anyhow::Result<String> {
    svg(panel_size(modes.len()), |root| {
        line_panels(root, modes, bins, "success (%)", 105.0, |mode| {
            vec![Line {
                label: "sampled grasps".into(),
                color: run_color(0),
                dashed: false,
                points: bins.iter().filter_map(|&b| Some((bin_cm(b), 100.0 * rate(mode, b)?))).collect(),
            }]
        })
    })
}
