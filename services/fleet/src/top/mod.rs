//! `phototaxis top`: a live view of every robot on this machine in the terminal, refreshed
//! about twice a second: per robot its state, episodes, steps/s, safe stops, restarts, loop
//! latency, CPU and memory, the age of its newest sample; the selected robot's processes
//! below. Keys are shown on the screen; `q` quits. It fits 80x24, so it serves over ssh.

mod probe;
mod view;

use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use phototaxis_runtime::registry::registered_robots;
use ratatui::crossterm::event::{self, Event, KeyCode, KeyEvent, KeyEventKind, KeyModifiers};

pub use probe::{ProcessRow, RobotRow};

/// How the robot table is sorted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SortKey {
    Robot,
    Cpu,
    Steps,
    LoopP99,
    SafeStops,
    Restarts,
}

impl SortKey {
    const ALL: [SortKey; 6] = [
        SortKey::Robot,
        SortKey::Cpu,
        SortKey::Steps,
        SortKey::LoopP99,
        SortKey::SafeStops,
        SortKey::Restarts,
    ];

    fn next(self) -> Self {
        let i = Self::ALL.iter().position(|k| *k == self).unwrap_or(0);
        Self::ALL[(i + 1) % Self::ALL.len()]
    }
}

/// `phototaxis top`'s options.
#[derive(Debug, Clone, clap::Args)]
pub struct TopArgs {
    /// Show only robots whose name contains this (`/` changes it on the screen).
    #[arg(long, default_value = "")]
    pub filter: String,
    /// The column the robots are sorted by (`s` changes it on the screen).
    #[arg(long, value_enum, default_value = "robot")]
    pub sort: SortKey,
    /// How often the screen is drawn, in ms.
    #[arg(long, default_value_t = 500, value_parser = clap::value_parser!(u64).range(100..=10_000))]
    pub refresh_ms: u64,
}

/// What is on the screen and how the user arranged it.
#[derive(Debug)]
pub struct App {
    /// The robots that pass the filter.
    pub rows: Vec<RobotRow>,
    /// Robots running on the machine, shown or not.
    pub on_machine: usize,
    pub sort: SortKey,
    pub reverse: bool,
    pub filter: String,
    pub editing_filter: bool,
    /// Index into the shown rows.
    pub selected: usize,
    quit: bool,
}

impl App {
    pub fn new(args: &TopArgs) -> Self {
        Self {
            rows: Vec::new(),
            on_machine: 0,
            sort: args.sort,
            reverse: false,
            filter: args.filter.clone(),
            editing_filter: false,
            selected: 0,
            quit: false,
        }
    }

    /// The rows that pass the filter, in the chosen order.
    pub fn shown(&self) -> Vec<&RobotRow> {
        let mut rows: Vec<&RobotRow> = self
            .rows
            .iter()
            .filter(|r| r.robot.contains(&self.filter))
            .collect();
        let key = |r: &RobotRow| -> f64 {
            match self.sort {
                SortKey::Robot => 0.0,
                SortKey::Cpu => r.cpu_percent,
                SortKey::Steps => r.steps_per_s,
                SortKey::LoopP99 => r.loop_p99_ms.unwrap_or(0.0),
                SortKey::SafeStops => r.safe_stops as f64,
                SortKey::Restarts => r.restarts as f64,
            }
        };
        rows.sort_by(|a, b| {
            // Figures largest first, names alphabetically; `r` turns either round.
            let by_figure = key(b).total_cmp(&key(a));
            by_figure.then_with(|| a.robot.cmp(&b.robot))
        });
        if self.reverse {
            rows.reverse();
        }
        rows
    }

    /// What a key does.
    pub fn key(&mut self, key: KeyEvent) {
        if key.kind != KeyEventKind::Press {
            return;
        }
        if self.editing_filter {
            match key.code {
                KeyCode::Enter => self.editing_filter = false,
                KeyCode::Esc => {
                    self.editing_filter = false;
                    self.filter.clear();
                }
                KeyCode::Backspace => {
                    self.filter.pop();
                }
                KeyCode::Char(c) => self.filter.push(c),
                _ => {}
            }
            self.selected = 0;
            return;
        }
        let shown = self.shown().len();
        match key.code {
            KeyCode::Char('q') => self.quit = true,
            KeyCode::Char('c') if key.modifiers.contains(KeyModifiers::CONTROL) => self.quit = true,
            KeyCode::Up | KeyCode::Char('k') => self.selected = self.selected.saturating_sub(1),
            KeyCode::Down | KeyCode::Char('j') => {
                self.selected = (self.selected + 1).min(shown.saturating_sub(1))
            }
            KeyCode::Char('s') => self.sort = self.sort.next(),
            KeyCode::Char('r') => self.reverse = !self.reverse,
            KeyCode::Char('/') => self.editing_filter = true,
            KeyCode::Esc => {
                self.filter.clear();
                self.selected = 0;
            }
            _ => {}
        }
    }

    fn keep_selection_on_screen(&mut self) {
        self.selected = self.selected.min(self.shown().len().saturating_sub(1));
    }
}

/// The robots being looked at, by name.
#[derive(Debug, Default)]
struct Probes {
    by_robot: BTreeMap<String, probe::Probe>,
}

impl Probes {
    /// Looks at every robot in the registry whose name contains `filter` (a robot `top`
    /// does not show is not looked at): new ones are opened, gone ones dropped. Returns
    /// their rows and how many robots the registry has.
    fn refresh(&mut self, filter: &str) -> (Vec<RobotRow>, usize) {
        let mut registered = registered_robots().unwrap_or_default();
        let all = registered.iter().filter(|r| r.alive).count();
        registered.retain(|r| r.robot.contains(filter));
        self.by_robot.retain(|name, p| {
            registered
                .iter()
                .any(|r| &r.robot == name && r.launcher_pid == p.robot().launcher_pid)
        });
        let mut rows = Vec::new();
        for r in registered {
            if !self.by_robot.contains_key(&r.robot) && r.alive {
                match probe::Probe::open(r.clone()) {
                    Ok(p) => {
                        self.by_robot.insert(r.robot.clone(), p);
                    }
                    Err(e) => rows.push(unreachable_row(&r.robot, &format!("{e:#}"))),
                }
            }
        }
        rows.extend(self.by_robot.values_mut().map(|p| p.row()));
        (rows, all)
    }

    fn drain(&mut self) {
        for p in self.by_robot.values_mut() {
            p.drain();
        }
    }
}

/// A robot `top` cannot look at (another user's, or one going away).
fn unreachable_row(robot: &str, why: &str) -> RobotRow {
    let state = if why.contains("permission") || why.contains("another user") {
        "no access"
    } else {
        "unreachable"
    };
    RobotRow {
        robot: robot.to_string(),
        state: state.into(),
        episodes: None,
        steps_per_s: 0.0,
        safe_stops: 0,
        restarts: 0,
        loop_p50_ms: None,
        loop_p99_ms: None,
        cpu_percent: 0.0,
        rss_mib: 0.0,
        sample_age_ms: None,
        processes: Vec::new(),
    }
}

/// Runs the view until `q`.
pub fn run(args: &TopArgs) -> Result<()> {
    if !std::io::stdout().is_terminal() {
        bail!("phototaxis top draws on a terminal; for text, use `phototaxis list` or `phototaxis status`");
    }
    // A log line on the terminal would tear the screen: while it draws, this process's
    // own warnings (a robot that went away while it was looked at) go nowhere.
    let stderr = rustix::io::dup(std::io::stderr()).context("cannot keep stderr")?;
    let null = std::fs::File::options()
        .write(true)
        .open("/dev/null")
        .context("cannot open /dev/null")?;
    rustix::stdio::dup2_stderr(&null).context("cannot set stderr aside")?;
    let mut terminal = ratatui::init();
    let result = show(&mut terminal, args);
    ratatui::restore();
    let _ = rustix::stdio::dup2_stderr(&stderr);
    result
}

fn show(terminal: &mut ratatui::DefaultTerminal, args: &TopArgs) -> Result<()> {
    let refresh = Duration::from_millis(args.refresh_ms);
    // The streams are read several times per refresh, so their buffers never fill.
    let drain = (refresh / 5).max(Duration::from_millis(20));
    let mut app = App::new(args);
    let mut probes = Probes::default();
    let mut next_refresh = Instant::now();
    loop {
        let now = Instant::now();
        if now >= next_refresh {
            (app.rows, app.on_machine) = probes.refresh(&app.filter);
            app.keep_selection_on_screen();
            terminal.draw(|frame| view::draw(frame, &app))?;
            next_refresh = now + refresh;
        }
        let wait = drain.min(next_refresh.saturating_duration_since(Instant::now()));
        if event::poll(wait)? {
            match event::read()? {
                Event::Key(key) => {
                    app.key(key);
                    if app.quit {
                        return Ok(());
                    }
                    terminal.draw(|frame| view::draw(frame, &app))?;
                }
                Event::Resize(..) => terminal.draw(|frame| view::draw(frame, &app)).map(|_| ())?,
                _ => {}
            }
        }
        probes.drain();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ratatui::backend::TestBackend;
    use ratatui::Terminal;

    fn row(robot: &str, cpu: f64, stops: u64) -> RobotRow {
        RobotRow {
            robot: robot.into(),
            state: "running".into(),
            episodes: Some((3, 10)),
            steps_per_s: 50.0,
            safe_stops: stops,
            restarts: 1,
            loop_p50_ms: Some(0.41),
            loop_p99_ms: Some(1.5),
            cpu_percent: cpu,
            rss_mib: 48.0,
            sample_age_ms: Some(12.0),
            processes: vec![ProcessRow {
                name: "learner",
                pid: 4242,
                state: "running",
                restarts: 1,
                cpu_percent: Some(0.7),
                rss_mib: Some(8.5),
            }],
        }
    }

    fn press(app: &mut App, code: KeyCode) {
        app.key(KeyEvent::new(code, KeyModifiers::NONE));
    }

    fn screen(app: &App) -> String {
        let mut terminal = Terminal::new(TestBackend::new(80, 24)).unwrap();
        terminal.draw(|f| view::draw(f, app)).unwrap();
        let buffer = terminal.backend().buffer();
        (0..24)
            .map(|y| (0..80).map(|x| buffer[(x, y)].symbol()).collect::<String>())
            .collect::<Vec<_>>()
            .join("\n")
    }

    fn app() -> App {
        let mut app = App::new(&TopArgs {
            filter: String::new(),
            sort: SortKey::Robot,
            refresh_ms: 500,
        });
        app.rows = vec![
            row("beta", 9.0, 0),
            row("alpha", 3.0, 2),
            row("gamma", 5.0, 1),
        ];
        app.on_machine = 4;
        app
    }

    #[test]
    fn keys_sort_filter_select_and_quit() {
        let mut app = app();
        let names = |app: &App| {
            app.shown()
                .iter()
                .map(|r| r.robot.clone())
                .collect::<Vec<_>>()
        };
        assert_eq!(names(&app), ["alpha", "beta", "gamma"]);
        press(&mut app, KeyCode::Char('s'));
        assert_eq!(app.sort, SortKey::Cpu);
        assert_eq!(names(&app), ["beta", "gamma", "alpha"]);
        press(&mut app, KeyCode::Char('r'));
        assert_eq!(names(&app), ["alpha", "gamma", "beta"]);
        press(&mut app, KeyCode::Char('/'));
        for c in "mm".chars() {
            press(&mut app, KeyCode::Char(c));
        }
        press(&mut app, KeyCode::Enter);
        assert_eq!(names(&app), ["gamma"]);
        press(&mut app, KeyCode::Esc);
        assert_eq!(names(&app).len(), 3);
        press(&mut app, KeyCode::Down);
        press(&mut app, KeyCode::Down);
        press(&mut app, KeyCode::Down);
        assert_eq!(app.selected, 2, "selection stays on the last robot");
        assert!(!app.quit);
        press(&mut app, KeyCode::Char('q'));
        assert!(app.quit);
    }

    #[test]
    fn the_screen_fits_80_by_24_with_every_figure_and_the_keys() {
        let text = screen(&app());
        for expected in [
            "phototaxis top: 4 robots, 3 shown; sort: robot a-z",
            "ROBOT",
            "AGEms",
            "alpha",
            "gamma",
            "3/10",
            "0.41",
            "1.50",
            "alpha: processes",
            "4242",
            "q quit",
        ] {
            assert!(
                text.contains(expected),
                "{expected:?} not on the screen:\n{text}"
            );
        }
    }

    #[test]
    fn an_empty_machine_says_so() {
        let mut app = app();
        app.rows.clear();
        app.on_machine = 0;
        let text = screen(&app);
        assert!(
            text.contains("no robot is running on this machine"),
            "{text}"
        );
    }
}
