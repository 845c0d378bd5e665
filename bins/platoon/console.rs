//! Standard output that never panics. `println!` panics when stdout is closed (`| head -1`)
//! or full (`> /dev/full`); here the first write error is remembered, later lines are dropped,
//! the command finishes its output files, and [`exit_status`] turns the error into the exit:
//! a closed pipe is a quiet exit (the reader chose to stop), any other error is reported.

use std::fmt;
use std::io::{ErrorKind, Write};
use std::sync::Mutex;

/// The first error met while writing to stdout.
static FIRST_ERROR: Mutex<Option<std::io::Error>> = Mutex::new(None);

/// Writes to stdout unless an earlier write failed (the `out!`/`outln!` macros call this).
pub fn write(args: fmt::Arguments) {
    let Ok(mut first) = FIRST_ERROR.lock() else {
        return;
    };
    if first.is_none() {
        if let Err(e) = std::io::stdout().lock().write_fmt(args) {
            *first = Some(e);
        }
    }
}

/// After the command: flushes stdout; `Err` with the message when writing failed other than
/// by a closed pipe (the reader stopped reading: a quiet exit).
pub fn exit_status() -> Result<(), String> {
    let flushed = std::io::stdout().flush();
    let Ok(mut first) = FIRST_ERROR.lock() else {
        return Ok(());
    };
    match first.take().or(flushed.err()) {
        Some(e) if e.kind() != ErrorKind::BrokenPipe => {
            Err(format!("writing to standard output: {e}"))
        }
        _ => Ok(()),
    }
}

/// `print!` that never panics.
macro_rules! out {
    ($($arg:tt)*) => { $crate::console::write(format_args!($($arg)*)) };
}

/// `println!` that never panics.
macro_rules! outln {
    () => { $crate::console::write(format_args!("\n")) };
    ($($arg:tt)*) => {
        $crate::console::write(format_args!("{}\n", format_args!($($arg)*)))
    };
}
