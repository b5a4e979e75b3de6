//! Line plots of the study (SVG): every line told apart by colour, dash pattern and marker,
//! its legend in a column beside the plotting area, never on the data.

use plotters::element::DashedPathElement;
use plotters::prelude::*;

const COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(230, 171, 2),
    RGBColor(117, 112, 179),
    RGBColor(27, 158, 119),
    RGBColor(0, 0, 0),
];

/// Dash patterns and markers that tell the lines of a panel apart without colour (a grey-scale
/// print, a colour-blind reader): line `i` takes `LOOKS[i]` and `COLORS[i]`.
const LOOKS: [(Dash, Marker); 6] = [
    (Dash::Solid, Marker::None),
    (Dash::Dashed, Marker::None),
    (Dash::Dotted, Marker::None),
    (Dash::Solid, Marker::Circle),
    (Dash::Dashed, Marker::Triangle),
    (Dash::Dotted, Marker::Cross),
];

/// Every how many points a line carries its marker.
const MARKER_EVERY: usize = 7;

/// Width of the legend column right of each panel's plotting area [px].
const LEGEND_WIDTH: u32 = 120;

pub(super) type PlotResult = Result<(), Box<dyn std::error::Error>>;

#[derive(Debug, Clone, Copy)]
enum Dash {
    Solid,
    Dashed,
    Dotted,
}

#[derive(Debug, Clone, Copy)]
enum Marker {
    None,
    Circle,
    Triangle,
    Cross,
}

/// One labelled line of a panel.
pub(super) struct Line {
    pub label: String,
    pub color: RGBColor,
    pub width: u32,
    dash: Dash,
    marker: Marker,
    pub points: Vec<(f64, f64)>,
}

impl Line {
    /// The `i`-th line of a panel: colour, dash and marker from the tables above.
    pub fn nth(i: usize, label: String, points: Vec<(f64, f64)>) -> Self {
        let (dash, marker) = LOOKS[i % LOOKS.len()];
        Self {
            label,
            color: COLORS[i % COLORS.len()],
            width: 2,
            dash,
            marker,
            points,
        }
    }

    /// The same line in another colour and width (e.g. a black reference).
    pub fn pen(self, color: RGBColor, width: u32) -> Self {
        Self {
            color,
            width,
            ..self
        }
    }
}

/// Draws the line's `path` with its dash pattern and its marker at each of `marks` (both in the
/// coordinates of `area`).
fn draw_line<DB, CT>(
    area: &DrawingArea<DB, CT>,
    line: &Line,
    path: Vec<CT::From>,
    marks: Vec<CT::From>,
) -> PlotResult
where
    DB: DrawingBackend,
    DB::ErrorType: 'static,
    CT: plotters::coord::CoordTranslate,
    CT::From: Clone + 'static,
{
    let style = line.color.stroke_width(line.width);
    match line.dash {
        Dash::Solid => area.draw(&PathElement::new(path, style))?,
        Dash::Dashed => area.draw(&DashedPathElement::new(path, 8, 4, style))?,
        Dash::Dotted => area.draw(&DashedPathElement::new(path, 2, 4, style))?,
    }
    for at in marks {
        match line.marker {
            Marker::None => {}
            Marker::Circle => area.draw(&Circle::new(at, 4, style))?,
            Marker::Triangle => area.draw(&TriangleMarker::new(at, 5, style))?,
            Marker::Cross => area.draw(&Cross::new(at, 4, style))?,
        }
    }
    Ok(())
}

/// A panel's axes: titles with units and the x range; `integer_x` puts a tick on whole numbers
/// only (cycles).
pub(super) struct Axes<'a> {
    pub x_desc: &'a str,
    pub y_desc: &'a str,
    pub x: std::ops::Range<f64>,
    pub integer_x: bool,
}

/// A panel with caption, axes, the given lines and their legend in a column right of the
/// plotting area, so that no legend covers data. `y` is a linear or a logarithmic range.
pub(super) fn line_panel<Y>(
    area: &DrawingArea<SVGBackend<'_>, plotters::coord::Shift>,
    caption: &str,
    axes: Axes<'_>,
    y: Y,
    lines: Vec<Line>,
) -> PlotResult
where
    Y: plotters::coord::ranged1d::AsRangedCoord<Value = f64>,
    Y::CoordDescType: plotters::coord::ranged1d::ValueFormatter<f64>,
{
    let width = area.dim_in_pixel().0;
    let (plot, legend) = area.split_horizontally(width.saturating_sub(LEGEND_WIDTH));
    let span = axes.x.end - axes.x.start;
    let mut chart = ChartBuilder::on(&plot)
        .caption(caption, ("sans-serif", 16))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(axes.x, y)?;
    let mut mesh = chart.configure_mesh();
    mesh.x_desc(axes.x_desc).y_desc(axes.y_desc);
    let integer = |x: &f64| format!("{x:.0}");
    if axes.integer_x {
        // at most one label per whole number (and one per 40 px): the key points, steps of
        // 1, 2 or 5, then fall on integers
        let room = (width.saturating_sub(LEGEND_WIDTH) / 40).max(2) as usize;
        mesh.x_labels((span.round() as usize + 1).min(room))
            .x_label_formatter(&integer);
    }
    // two significant digits: a log axis's key points are not round in binary
    let short = |v: &f64| {
        let magnitude = if *v == 0.0 {
            0.0
        } else {
            v.abs().log10().floor()
        };
        let digits = (1.0 - magnitude).clamp(0.0, 6.0) as usize;
        format!("{v:.digits$}")
    };
    mesh.y_label_formatter(&short)
        .x_max_light_lines(1)
        .y_max_light_lines(1);
    mesh.draw()?;
    let data = chart.plotting_area();
    for line in &lines {
        let marks = line.points.iter().step_by(MARKER_EVERY).copied().collect();
        draw_line(data, line, line.points.clone(), marks)?;
    }
    for (i, line) in lines.iter().enumerate() {
        let y = 40 + 20 * i as i32;
        draw_line(&legend, line, vec![(4, y), (38, y)], vec![(21, y)])?;
        legend.draw(&Text::new(
            line.label.clone(),
            (44, y - 7),
            ("sans-serif", 13),
        ))?;
    }
    Ok(())
}
