//! How `top` draws its screen: a table of robots, the selected robot's processes, and the
//! keys, laid out to fit 80x24.

use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Modifier, Style};
use ratatui::text::Line;
use ratatui::widgets::{Block, Borders, Paragraph, Row, Table, TableState};
use ratatui::Frame;

use super::probe::RobotRow;
use super::{App, SortKey};

/// The robot table's columns: header, width (the robot's name takes what is left).
const COLUMNS: [(&str, u16); 11] = [
    ("ROBOT", 0),
    ("STATE", 10),
    ("EPIS", 6),
    ("STEP/S", 6),
    ("STOPS", 5),
    ("RST", 3),
    ("P50ms", 5),
    ("P99ms", 5),
    ("CPU%", 5),
    ("RSS M", 5),
    ("AGEms", 5),
];

pub fn draw(frame: &mut Frame, app: &App) {
    let shown = app.shown();
    let [title, table, detail, keys] = Layout::vertical([
        Constraint::Length(1),
        Constraint::Min(4),
        Constraint::Length(9),
        Constraint::Length(1),
    ])
    .areas(frame.area());
    frame.render_widget(Paragraph::new(title_line(app, shown.len())), title);
    draw_robots(frame, table, app, &shown);
    draw_processes(frame, detail, shown.get(app.selected));
    frame.render_widget(Paragraph::new(keys_line(app)), keys);
}

fn title_line(app: &App, shown: usize) -> String {
    let order = match (app.sort, app.reverse) {
        (SortKey::Robot, false) => "a-z",
        (SortKey::Robot, true) => "z-a",
        (_, false) => "largest first",
        (_, true) => "smallest first",
    };
    let mut text = format!(
        "phototaxis top: {} robots, {shown} shown; sort: {} {order}",
        app.on_machine,
        app.sort.name()
    );
    if !app.filter.is_empty() || app.editing_filter {
        text += &format!("; filter: {}", app.filter);
        if app.editing_filter {
            text.push('_');
        }
    }
    text
}

fn keys_line(app: &App) -> String {
    if app.editing_filter {
        "type a part of the robot's name, Enter: keep it, Esc: no filter".into()
    } else {
        "q quit  up/down select  s sort  r reverse  / filter  Esc clear filter".into()
    }
}

fn draw_robots(frame: &mut Frame, area: Rect, app: &App, shown: &[&RobotRow]) {
    let header = Row::new(COLUMNS.map(|(name, _)| name))
        .style(Style::new().add_modifier(Modifier::BOLD | Modifier::REVERSED));
    let rows = shown.iter().map(|r| {
        Row::new([
            r.robot.clone(),
            r.state.clone(),
            r.episodes
                .map_or("-".into(), |(done, all)| format!("{done}/{all}")),
            number(r.steps_per_s),
            r.safe_stops.to_string(),
            r.restarts.to_string(),
            r.loop_p50_ms.map_or("-".into(), number),
            r.loop_p99_ms.map_or("-".into(), number),
            number(r.cpu_percent),
            number(r.rss_mib),
            r.sample_age_ms.map_or("-".into(), age),
        ])
    });
    let widths = COLUMNS.map(|(_, width)| match width {
        0 => Constraint::Min(8),
        w => Constraint::Length(w),
    });
    let table = Table::new(rows, widths)
        .header(header)
        .row_highlight_style(Style::new().add_modifier(Modifier::REVERSED));
    let mut state =
        TableState::default().with_selected((!shown.is_empty()).then_some(app.selected));
    frame.render_stateful_widget(table, area, &mut state);
    if shown.is_empty() {
        let note = if app.on_machine == 0 {
            "no robot is running on this machine"
        } else {
            "no robot matches the filter"
        };
        let below_header = Rect {
            y: area.y + 1,
            height: area.height.saturating_sub(1),
            ..area
        };
        frame.render_widget(Paragraph::new(note), below_header);
    }
}

fn draw_processes(frame: &mut Frame, area: Rect, robot: Option<&&RobotRow>) {
    let title = robot.map_or(" processes ".into(), |r| {
        format!(" {}: processes ", r.robot)
    });
    let block = Block::new().borders(Borders::TOP).title(Line::from(title));
    let rows = robot.into_iter().flat_map(|r| {
        r.processes.iter().map(|p| {
            Row::new([
                p.name.to_string(),
                if p.pid == 0 {
                    "-".into()
                } else {
                    p.pid.to_string()
                },
                p.state.to_string(),
                p.restarts.to_string(),
                p.cpu_percent.map_or("-".into(), number),
                p.rss_mib.map_or("-".into(), number),
            ])
        })
    });
    let header = Row::new(["PROCESS", "PID", "STATE", "RESTARTS", "CPU%", "RSS MiB"])
        .style(Style::new().add_modifier(Modifier::BOLD));
    let widths = [10, 8, 11, 8, 6, 8].map(Constraint::Length);
    let table = Table::new(rows, widths).header(header).block(block);
    frame.render_widget(table, area);
}

/// A figure in at most five characters, with the decimals that fit.
fn number(v: f64) -> String {
    if !v.is_finite() {
        "-".into()
    } else if v < 10.0 {
        format!("{v:.2}")
    } else if v < 100.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.0}")
    }
}

fn age(ms: f64) -> String {
    if ms < 10_000.0 {
        format!("{ms:.0}")
    } else {
        format!("{:.0}s", ms / 1000.0)
    }
}

impl SortKey {
    fn name(self) -> &'static str {
        match self {
            SortKey::Robot => "robot",
            SortKey::Cpu => "cpu",
            SortKey::Steps => "steps/s",
            SortKey::LoopP99 => "p99",
            SortKey::SafeStops => "stops",
            SortKey::Restarts => "restarts",
        }
    }
}
