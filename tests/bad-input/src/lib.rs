//! Generated bad input for the property tests of every parser of outside input (robot link
//! lines, config, resume and checkpoint files, recordings, command lines, network
//! payloads).
//!
//! Random bytes rarely get past a parser's first check, so most inputs are a valid input
//! mutated: bits flipped, bytes inserted or cut out, pieces repeated elsewhere, the file cut
//! short, lines dropped or repeated, and numbers replaced by the values that break code
//! which trusts its numbers (NaN, infinities, negatives, zero, the edges of the integer
//! types). [`check_all`] runs a check on such inputs from a fixed seed, so every run (CI's
//! included) sees the same inputs, and prints how many it checked.

use std::cell::Cell;
use std::fmt::Debug;
use std::time::Instant;

use proptest::collection::vec;
use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, RngSeed, TestCaseError, TestRunner};

pub use proptest;

/// How many inputs a parser's property test checks.
pub const CASES: u32 = 100_000;

/// Values that break code trusting its numbers, in the spellings parsers meet: Rust's
/// `f64` parser, TOML, JSON, and the edges of `u8`/`u16`/`u32`/`u64`/`i64`.
pub const EXTREME_NUMBERS: &[&str] = &[
    "0",
    "-0",
    "-1",
    "1",
    "0.0",
    "-0.0",
    "nan",
    "NaN",
    "-nan",
    "inf",
    "-inf",
    "+inf",
    "infinity",
    "1e309",
    "-1e309",
    "1e-320",
    "5e-324",
    "1e23",
    "255",
    "256",
    "65535",
    "65536",
    "4294967295",
    "4294967296",
    "9223372036854775807",
    "9223372036854775808",
    "-9223372036854775808",
    "18446744073709551615",
    "18446744073709551616",
    "340282366920938463463374607431768211456",
    "0x7f",
    "1_000",
    "1.",
    ".5",
    "-",
    "",
];

/// A script's bytes, read in order; past its end, zeros.
struct Script<'a>(&'a [u8]);

impl Script<'_> {
    fn byte(&mut self) -> u8 {
        match self.0.split_first() {
            Some((b, rest)) => {
                self.0 = rest;
                *b
            }
            None => 0,
        }
    }

    /// A position in `0..=len` (or an index below `len`, with `below`).
    fn position(&mut self, len: usize, below: bool) -> usize {
        let fraction = u16::from_le_bytes([self.byte(), self.byte()]) as usize;
        let span = if below { len } else { len + 1 };
        (fraction * span) >> 16
    }
}

/// Where the numbers of `input` are: runs of digits with their sign, point and exponent.
fn numbers(input: &[u8]) -> Vec<(usize, usize)> {
    let mut found = Vec::new();
    let mut i = 0;
    while i < input.len() {
        if input[i].is_ascii_digit() {
            let mut start = i;
            if start > 0 && matches!(input[start - 1], b'-' | b'+') {
                start -= 1;
            }
            while i < input.len() && matches!(input[i], b'0'..=b'9' | b'.' | b'e' | b'E' | b'_') {
                i += 1;
            }
            found.push((start, i));
        } else {
            i += 1;
        }
    }
    found
}

/// The byte ranges of `input`'s lines, each with its `\n`.
fn lines(input: &[u8]) -> Vec<(usize, usize)> {
    let mut found = Vec::new();
    let mut start = 0;
    for (i, b) in input.iter().enumerate() {
        if *b == b'\n' {
            found.push((start, i + 1));
            start = i + 1;
        }
    }
    if start < input.len() {
        found.push((start, input.len()));
    }
    found
}

/// One edit of `input`, read from `script`: a bit flipped, a byte set, bytes inserted or
/// cut out, the input cut short, a piece of it repeated elsewhere, a token put in, a number
/// replaced by a token (three times as likely: numbers are where parsers trust their
/// input), a line dropped or repeated.
fn edit(input: &mut Vec<u8>, script: &mut Script, tokens: &[&str]) {
    let len = input.len();
    let kind = script.byte() % 12;
    let at = script.position(len, false);
    let (a, b) = (script.byte(), script.byte());
    let token = tokens[usize::from(a) % tokens.len()].bytes();
    match kind {
        0 if len > 0 => input[at.min(len - 1)] ^= 1 << (a % 8),
        1 if len > 0 => input[at.min(len - 1)] = a,
        2 => {
            let bytes = if b % 2 == 0 { vec![a] } else { vec![a, b] };
            input.splice(at..at, bytes);
        }
        3 => {
            input.drain(at..(at + 1 + usize::from(a % 32)).min(len));
        }
        4 => input.truncate(at),
        5 if len > 0 => {
            let from = at.min(len - 1);
            let piece = input[from..(from + 1 + usize::from(a % 64)).min(len)].to_vec();
            let to = (usize::from(b) * (len + 1)) >> 8;
            input.splice(to..to, piece);
        }
        6 => {
            input.splice(at..(at + usize::from(b % 12)).min(len), token);
        }
        7..=9 => {
            let found = numbers(input);
            if !found.is_empty() {
                let (start, end) = found[(at * found.len() / (len + 1)).min(found.len() - 1)];
                input.splice(start..end, token);
            }
        }
        10 | 11 => {
            let found = lines(input);
            if !found.is_empty() {
                let (start, end) = found[(at * found.len() / (len + 1)).min(found.len() - 1)];
                if kind == 10 {
                    input.drain(start..end);
                } else {
                    let line = input[start..end].to_vec();
                    let to = found[usize::from(b) * found.len() / 256].0;
                    input.splice(to..to, line);
                }
            }
        }
        // An edit that needs a byte, of an empty input.
        _ => {}
    }
}

/// A generated input: bytes, shown as text (the bytes that are not UTF-8 replaced) when a
/// failing one is reported.
#[derive(Clone, PartialEq, Eq)]
pub struct Input(pub Vec<u8>);

impl Debug for Input {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} bytes {:?}",
            self.0.len(),
            String::from_utf8_lossy(&self.0)
        )
    }
}

impl std::ops::Deref for Input {
    type Target = Vec<u8>;

    fn deref(&self) -> &Vec<u8> {
        &self.0
    }
}

/// How a parser's inputs are drawn: how many in a hundred are random bytes (up to
/// `max_random` of them) and how many a valid input cut short (then edited once), the
/// rest a valid input with one to six edits. A parser that costs much per byte (TOML in a
/// debug build: a quarter of a millisecond for a learner's checkpoint) takes more of the
/// cheap kinds.
#[derive(Debug, Clone, Copy)]
pub struct Mix {
    pub random_percent: u8,
    pub truncated_percent: u8,
    pub max_random: usize,
}

impl Mix {
    /// One in five random, none cut short on purpose, up to `max_random` random bytes.
    pub fn mostly_edits(max_random: usize) -> Self {
        Self {
            random_percent: 20,
            truncated_percent: 0,
            max_random,
        }
    }
}

/// The input a script stands for (see [`Mix`]).
fn build(valid: &[Vec<u8>], tokens: &[&str], mix: Mix, script: &[u8]) -> Vec<u8> {
    let mut script = Script(script);
    let mode = script.byte() % 100;
    if mode < mix.random_percent {
        return script.0.to_vec();
    }
    let mut input = valid[usize::from(script.byte()) % valid.len()].clone();
    if mode < mix.random_percent.saturating_add(mix.truncated_percent) {
        let at = script.position(input.len(), false);
        input.truncate(at);
        edit(&mut input, &mut script, tokens);
        return input;
    }
    let edits = 1 + mode % 6;
    for _ in 0..edits {
        edit(&mut input, &mut script, tokens);
    }
    input
}

/// Bad input near `valid`: each drawn as a script of random bytes (so proptest shrinks a
/// failing one to a short script), which stands for random bytes, one of `valid` cut
/// short, or one of `valid` with a few edits, as `mix` says. Numbers are replaced by
/// [`EXTREME_NUMBERS`] or one of `tokens` (words the parser looks for, so edits get past
/// its first checks).
///
/// Proptest's own structured strategies cost hundreds of microseconds per input in a
/// debug build; a byte script costs tens, so 100,000 inputs take seconds.
pub fn bad_bytes_mixed(
    valid: Vec<Vec<u8>>,
    tokens: &'static [&'static str],
    mix: Mix,
) -> BoxedStrategy<Input> {
    assert!(!valid.is_empty(), "mutations need a valid input");
    let all: Vec<&'static str> = EXTREME_NUMBERS.iter().chain(tokens).copied().collect();
    vec(any::<u8>(), 0..=mix.max_random.max(32))
        .prop_map(move |script| Input(build(&valid, &all, mix, &script)))
        .boxed()
}

/// [`bad_bytes_mixed`] with [`Mix::mostly_edits`].
pub fn bad_bytes(
    valid: Vec<Vec<u8>>,
    tokens: &'static [&'static str],
    max_random: usize,
) -> BoxedStrategy<Input> {
    bad_bytes_mixed(valid, tokens, Mix::mostly_edits(max_random))
}

/// [`bad_bytes`] as text, invalid UTF-8 replaced, for parsers that take a `&str`.
pub fn bad_text(
    valid: &[&str],
    tokens: &'static [&'static str],
    max_random: usize,
) -> BoxedStrategy<String> {
    let valid = valid.iter().map(|s| s.as_bytes().to_vec()).collect();
    bad_bytes(valid, tokens, max_random)
        .prop_map(|bytes| String::from_utf8_lossy(&bytes.0).into_owned())
        .boxed()
}

/// A temporary folder for the files a test writes, in memory (`/dev/shm`) where there is
/// one: a file rewritten 100,000 times on a journaling disk waits for the disk.
pub fn scratch_dir() -> std::io::Result<tempfile::TempDir> {
    let shm = std::path::Path::new("/dev/shm");
    let builder = {
        let mut b = tempfile::Builder::new();
        b.prefix("phototaxis-bad-input-");
        b
    };
    if shm.is_dir() {
        if let Ok(dir) = builder.tempdir_in(shm) {
            return Ok(dir);
        }
    }
    builder.tempdir()
}

/// Ok when `error` names one of `names` (a field, a file, a value), else why not.
pub fn names(error: &str, names: &[&str]) -> Result<(), String> {
    if names.iter().any(|n| error.contains(n)) {
        Ok(())
    } else {
        Err(format!("the error {error:?} names none of {names:?}"))
    }
}

/// Checks `cases` inputs drawn from `strategy` (seeded with `seed`) with `check`, which
/// says what is wrong with the parser's answer; a panic or an `Err` fails the test with
/// the smallest failing input proptest finds. Prints and returns how many inputs were
/// checked.
pub fn check_all<S>(
    name: &str,
    seed: u64,
    cases: u32,
    strategy: S,
    check: impl Fn(S::Value) -> Result<(), String>,
) -> u64
where
    S: Strategy,
    S::Value: Debug,
{
    let config = Config {
        cases,
        rng_seed: RngSeed::Fixed(seed),
        // ChaCha, the default, is a third of the run time in a debug build; test inputs
        // need no cryptographic generator.
        rng_algorithm: RngAlgorithm::XorShift,
        failure_persistence: None,
        ..Config::default()
    };
    let mut runner = TestRunner::new(config);
    let checked = Cell::new(0u64);
    let started = Instant::now();
    let outcome = runner.run(&strategy, |input| {
        checked.set(checked.get() + 1);
        check(input).map_err(TestCaseError::fail)
    });
    if let Err(e) = outcome {
        panic!("{name}: {e}");
    }
    let n = checked.get();
    // Written to the process's stderr, not through `eprintln!`, which the test harness
    // captures: the count shows in every test run, CI's included.
    let line = format!(
        "{name}: {n} generated inputs checked in {:.2} s\n",
        started.elapsed().as_secs_f64()
    );
    let _ = std::io::Write::write_all(&mut std::io::stderr(), line.as_bytes());
    n
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edits_stay_inside_the_input_and_numbers_are_found() {
        assert_eq!(numbers(b"a = -12.5e3\nb = 7"), vec![(4, 11), (16, 17)]);
        assert_eq!(lines(b"a\nbc\nd"), vec![(0, 2), (2, 5), (5, 6)]);
        let valid = vec![b"period_ms = 450\nruns = 1\n".to_vec(), Vec::new()];
        let changed = Cell::new(0);
        let n = check_all(
            "edits",
            1,
            2000,
            bad_bytes(valid.clone(), &["x"], 64),
            |input| {
                changed.set(changed.get() + u32::from(!valid.contains(&input.0)));
                Ok(())
            },
        );
        assert_eq!(n, 2000);
        assert!(changed.get() > 1200, "{} of 2000 changed", changed.get());
    }
}
