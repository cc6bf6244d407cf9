//! Generated lines against both ends of the robot link's parser: every line is a message
//! that prints back as itself, or is refused with an error that quotes the line and names
//! the field at fault.

use phototaxis_bad_input::{bad_text, check_all, names, CASES};

use crate::protocol::{Reply, Request};

/// The words the parsers look for, so mutations get past the first check.
const WORDS: &[&str] = &[
    "SCAN",
    "STOP",
    "PING",
    "PLACE",
    "DRIVE",
    "settle",
    "FRAME",
    "DONE",
    "PONG",
    "ERR",
    "protocol",
    "stalled",
    "unplugged",
    "timeout",
    " ",
    "  ",
    "\n",
    "\r\n",
    "\t",
];

/// What every refusal of `line` must say: the line itself, and what in it is wrong.
fn refusal_names_the_line(line: &str, error: &str, what: &[&str]) -> Result<(), String> {
    let quoted = format!("{:?}", line.trim_end());
    if !error.contains(&quoted) {
        return Err(format!(
            "the error {error:?} does not quote the line {quoted}"
        ));
    }
    names(error, what)
}

#[test]
fn every_generated_request_line_is_parsed_or_refused_by_name() {
    let valid = [
        "SCAN 3\n",
        "SCAN 12 settle\n",
        "STOP 4\n",
        "PING 5\n",
        "PLACE 11\n",
        "DRIVE 6 11.1 -4.5 450\n",
        "DRIVE 18446744073709551615 0 -0 4294967295\n",
    ];
    let n = check_all(
        "request lines",
        23,
        CASES,
        bad_text(&valid, WORDS, 48),
        |line| match Request::parse(&line) {
            Ok(request) => {
                if let Request::Drive {
                    left_cm_s,
                    right_cm_s,
                    ..
                } = request
                {
                    if !(left_cm_s.is_finite() && right_cm_s.is_finite()) {
                        return Err(format!("{line:?} drives at a speed that is not finite"));
                    }
                }
                let again = Request::parse(&request.to_string());
                if again != Ok(request) {
                    return Err(format!("{request:?} prints as a line read as {again:?}"));
                }
                Ok(())
            }
            Err(e) => refusal_names_the_line(
                &line,
                &e.0,
                &["seq", "speed", "ms", "takes", "unknown request"],
            ),
        },
    );
    assert!(n >= u64::from(CASES));
}

#[test]
fn every_generated_reply_line_is_parsed_or_refused_by_name() {
    let valid = [
        "FRAME 7 58 61.5 0 1 0\n",
        "FRAME 18446744073709551615 1e300 -0.5 100 0 0\n",
        "DONE 8\n",
        "PONG 9\n",
        "ERR 10 wrong-device in1: expected lego-ev3-color, found lego-ev3-touch\n",
        "ERR 0 protocol unknown request \"JUMP\" in \"JUMP 1\"\n",
        "ERR 3 timeout\n",
    ];
    let n = check_all(
        "reply lines",
        24,
        CASES,
        bad_text(&valid, WORDS, 48),
        |line| {
            match Reply::parse(&line) {
                // What a reply prints is its one canonical line (a NaN reading is no equal
                // of itself, so the lines are compared).
                Ok(reply) => {
                    let printed = reply.to_string();
                    match Reply::parse(&printed) {
                        Ok(again) if again.to_string() == printed => Ok(()),
                        other => Err(format!(
                            "{reply:?} prints as {printed:?}, read as {other:?}"
                        )),
                    }
                }
                Err(e) => refusal_names_the_line(
                    &line,
                    &e.0,
                    &[
                        "seq",
                        "light",
                        "touch",
                        "takes",
                        "error kind",
                        "unknown reply",
                    ],
                ),
            }
        },
    );
    assert!(n >= u64::from(CASES));
}
