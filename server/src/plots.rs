//! SVG figures of one simulated trial, like the paper's: the top-down
//! trajectories of wrist and tool coloured by mode (Fig. 7), the force over
//! time with the contact and release thresholds, and the intention ribbon,
//! HIT against ground truth (Fig. 8).
//!
//! Data flow: a recorded [`Trial`] (30 Hz trace) → three `.svg` files.

use std::path::Path;

use anyhow::{Context, Result, anyhow};
use plotters::prelude::*;
use tandem_shared::Mode;
use tandem_shared::robot::workcell::Workcell;
use tandem_shared::sim::trial::{TraceFrame, Trial};

const COEXISTENCE: RGBColor = RGBColor(31, 119, 180);
const APPROACH: RGBColor = RGBColor(214, 39, 40);
const GUIDANCE: RGBColor = RGBColor(255, 127, 14);
const WRIST: RGBColor = RGBColor(44, 160, 44);

fn mode_colour(mode: Mode) -> RGBColor {
    match mode {
        Mode::Coexistence => COEXISTENCE,
        Mode::Approach => APPROACH,
        Mode::Guidance => GUIDANCE,
    }
}

/// Writes `<system>_trajectory.svg`, `<system>_force.svg`, `<system>_ribbon.svg`.
pub fn write_trial(dir: &Path, trial: &Trial, cell: &Workcell) -> Result<()> {
    let name = trial.system.as_str();
    let plot = |kind: &str, f: &dyn Fn(&Path) -> Result<()>| {
        let path = dir.join(format!("{name}_{kind}.svg"));
        f(&path).with_context(|| format!("{}: cannot draw", path.display()))
    };
    plot("trajectory", &|p| trajectory(p, trial, cell))?;
    plot("force", &|p| force(p, trial))?;
    plot("ribbon", &|p| ribbon(p, trial))?;
    Ok(())
}

fn err<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow!("{e}")
}

fn trajectory(path: &Path, trial: &Trial, cell: &Workcell) -> Result<()> {
    let root = SVGBackend::new(path, (720, 640)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("{}: wrist and tool, top-down (m)", trial.system.as_str()), ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(44)
        .build_cartesian_2d(0.0..1.0f64, -0.55..0.55f64)
        .map_err(err)?;
    chart.configure_mesh().x_desc("x (m)").y_desc("y (m)").draw().map_err(err)?;
    let base = cell.in_base_frame();
    for region in &base.region {
        let h = region.half_size.map_or((0.03, 0.03), |h| (h.x, h.y));
        let c = region.center;
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(c.x - h.0, c.y - h.1), (c.x + h.0, c.y + h.1)],
                BLACK.mix(0.5).stroke_width(1),
            )))
            .map_err(err)?;
        chart
            .draw_series(std::iter::once(Text::new(
                region.name.clone(),
                (c.x - h.0, c.y + h.1 + 0.03),
                ("sans-serif", 13),
            )))
            .map_err(err)?;
    }
    chart
        .draw_series(LineSeries::new(trial.trace.iter().map(|f| (f.wrist[0], f.wrist[1])), WRIST.mix(0.8)))
        .map_err(err)?
        .label("wrist")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 18, y)], WRIST));
    for pair in trial.trace.windows(2) {
        let colour = mode_colour(pair[1].mode);
        chart
            .draw_series(std::iter::once(PathElement::new(
                [(pair[0].tool[0], pair[0].tool[1]), (pair[1].tool[0], pair[1].tool[1])],
                colour.stroke_width(2),
            )))
            .map_err(err)?;
    }
    for (label, colour) in
        [("tool: coexistence", COEXISTENCE), ("tool: approach", APPROACH), ("tool: guidance", GUIDANCE)]
    {
        chart
            .draw_series(std::iter::empty::<PathElement<(f64, f64)>>())
            .map_err(err)?
            .label(label)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], colour.stroke_width(2)));
    }
    chart.configure_series_labels().border_style(BLACK).background_style(WHITE.mix(0.9)).draw().map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}

fn force(path: &Path, trial: &Trial) -> Result<()> {
    let root = SVGBackend::new(path, (900, 320)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let end = trial.trace.last().map_or(1.0, |f| f.t);
    let top = trial.trace.iter().map(|f| f.force_n).fold(25.0, f64::max).min(120.0);
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("{}: force at the tool (N)", trial.system.as_str()), ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(44)
        .build_cartesian_2d(0.0..end, 0.0..top)
        .map_err(err)?;
    chart.configure_mesh().x_desc("t (s)").y_desc("|F| (N)").draw().map_err(err)?;
    for pair in trial.trace.windows(2) {
        let colour = mode_colour(pair[1].mode);
        chart
            .draw_series(std::iter::once(PathElement::new(
                [(pair[0].t, pair[0].force_n.min(top)), (pair[1].t, pair[1].force_n.min(top))],
                colour.stroke_width(1),
            )))
            .map_err(err)?;
    }
    for (level, label) in [(20.0, "contact 20 N"), (3.0, "release 3 N")] {
        chart
            .draw_series(LineSeries::new([(0.0, level), (end, level)], BLACK.mix(0.4)))
            .map_err(err)?
            .label(label)
            .legend(|(x, y)| PathElement::new([(x, y), (x + 18, y)], BLACK.mix(0.4)));
    }
    chart.configure_series_labels().border_style(BLACK).background_style(WHITE.mix(0.9)).draw().map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}

/// Rows of the ribbon: a label for each frame, or `None` where the system
/// has no estimate.
type Row<'a> = (&'a str, Box<dyn Fn(&TraceFrame) -> Option<usize> + 'a>);

fn ribbon(path: &Path, trial: &Trial) -> Result<()> {
    let labels = &trial.labels;
    let palette: Vec<RGBColor> =
        (0..labels.len()).map(|i| Palette99::pick(i).to_rgba().rgb()).map(|(r, g, b)| RGBColor(r, g, b)).collect();
    let coop = |c: bool| if c { 1 } else { 0 };
    let rows: Vec<Row> = vec![
        ("task: HIT", Box::new(|f: &TraceFrame| f.predicted_task)),
        ("task: truth", Box::new(|f: &TraceFrame| Some(f.truth_task))),
        ("interaction: HIT", Box::new(move |f: &TraceFrame| f.predicted_cooperation.map(coop))),
        ("interaction: truth", Box::new(move |f: &TraceFrame| Some(coop(f.truth_cooperation)))),
        ("verification: HIT", Box::new(move |f: &TraceFrame| f.predicted_normal.map(coop))),
        ("verification: truth", Box::new(move |f: &TraceFrame| f.predicted_normal.map(|_| coop(f.truth_cooperation)))),
    ];
    let root = SVGBackend::new(path, (900, 90 + 36 * rows.len() as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let end = trial.trace.last().map_or(1.0, |f| f.t);
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("{}: most likely intention, HIT against ground truth", trial.system.as_str()),
            ("sans-serif", 18),
        )
        .margin(12)
        .margin_top(40)
        .x_label_area_size(30)
        .y_label_area_size(150)
        .build_cartesian_2d(0.0..end, 0.0..rows.len() as f64)
        .map_err(err)?;
    chart.configure_mesh().disable_mesh().disable_y_axis().x_desc("t (s)").draw().map_err(err)?;
    // Row names at each row's middle (tick labels would sit on the edges).
    for (i, (name, _)) in rows.iter().enumerate() {
        let (x, y) = chart.backend_coord(&(0.0, (rows.len() - 1 - i) as f64 + 0.5));
        root.draw(&Text::new(name.to_string(), (x - 140, y - 7), ("sans-serif", 13))).map_err(err)?;
    }
    // A key for the task labels, and for the two-valued rows.
    let mut x = 170;
    for (label, colour) in labels.iter().zip(&palette) {
        root.draw(&Rectangle::new([(x, 6), (x + 12, 18)], colour.filled())).map_err(err)?;
        root.draw(&Text::new(label.clone(), (x + 16, 6), ("sans-serif", 12))).map_err(err)?;
        x += 22 + 7 * label.len() as i32;
    }
    for (label, colour) in
        [("cooperation / normal", RGBColor(255, 127, 14)), ("coexistence / abnormal", RGBColor(31, 119, 180))]
    {
        root.draw(&Rectangle::new([(x, 6), (x + 12, 18)], colour.filled())).map_err(err)?;
        root.draw(&Text::new(label, (x + 16, 6), ("sans-serif", 12))).map_err(err)?;
        x += 30 + 7 * label.len() as i32;
    }
    let two = [RGBColor(31, 119, 180), RGBColor(255, 127, 14)];
    for (i, (name, label_of)) in rows.iter().enumerate() {
        let y = (rows.len() - 1 - i) as f64;
        let binary = !name.starts_with("task");
        for pair in trial.trace.windows(2) {
            let Some(label) = label_of(&pair[0]) else { continue };
            let colour = if binary { two[label.min(1)] } else { palette[label % palette.len()] };
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(pair[0].t, y + 0.15), (pair[1].t, y + 0.85)],
                    colour.filled(),
                )))
                .map_err(err)?;
        }
    }
    root.present().map_err(err)?;
    Ok(())
}
