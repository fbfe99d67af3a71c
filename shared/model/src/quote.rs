//! What an error quotes of a value it refuses: enough to recognise it, never all of a value of
//! megabytes (a configuration value, a key in a file) twice over in a terminal.

use std::borrow::Cow;

/// Characters of a value an error quotes.
pub const MAX_QUOTED_CHARS: usize = 80;

/// Characters of one line of a parser's message quoted in an error: the parser shows the line it
/// failed on, and names the value again; a line of its own prose is far shorter.
pub const MAX_QUOTED_LINE_CHARS: usize = 1000;

/// `text` itself if it has at most `max` characters, else its first `max` and its length:
/// `aaaa… (10485760 bytes)`.
pub fn abridge_to(text: &str, max: usize) -> Cow<'_, str> {
    match text.char_indices().nth(max) {
        None => Cow::Borrowed(text),
        Some((end, _)) => Cow::Owned(format!("{}… ({} bytes)", &text[..end], text.len())),
    }
}

/// A value as an error quotes it: at most [`MAX_QUOTED_CHARS`] characters and its length.
pub fn abridge(text: &str) -> Cow<'_, str> {
    abridge_to(text, MAX_QUOTED_CHARS)
}

/// A parser's (multi-line) message with each line abridged to [`MAX_QUOTED_LINE_CHARS`], each
/// `` `quoted` `` or `"quoted"` run in it to [`MAX_QUOTED_CHARS`], and the line of `^` marking
/// where the error is to as many.
pub fn abridge_message(message: &str) -> String {
    message
        .lines()
        .map(|line| match abridge_marker(line) {
            Some(marker) => marker,
            None => abridge_to(&abridge_quoted(line), MAX_QUOTED_LINE_CHARS).into_owned(),
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// A line such as `  |     ^^^^^^^` cut [`MAX_QUOTED_CHARS`] after its first `^`.
fn abridge_marker(line: &str) -> Option<String> {
    let start = line.find('^')?;
    if !line.bytes().all(|b| matches!(b, b' ' | b'|' | b'^')) {
        return None;
    }
    let end = start + MAX_QUOTED_CHARS;
    Some(if line.len() > end {
        format!("{}…", &line[..end])
    } else {
        line.to_string()
    })
}

/// Each run between a pair of backticks or double quotes abridged.
fn abridge_quoted(line: &str) -> String {
    let mut out = String::with_capacity(line.len().min(4 * MAX_QUOTED_LINE_CHARS));
    let mut rest = line;
    while let Some(open) = rest.find(['`', '"']) {
        let quote = rest.as_bytes()[open] as char;
        let Some(len) = rest[open + 1..].find(quote) else {
            break;
        };
        out.push_str(&rest[..=open]);
        out.push_str(&abridge(&rest[open + 1..open + 1 + len]));
        out.push(quote);
        rest = &rest[open + 2 + len..];
    }
    out.push_str(rest);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn long_values_are_quoted_by_their_start_and_their_size() {
        assert_eq!(abridge("mdgps"), "mdgps");
        let huge = "x".repeat(10 << 20);
        let q = abridge(&huge);
        assert_eq!(q, format!("{}… (10485760 bytes)", "x".repeat(80)));
        // Characters, not bytes: never a cut inside one.
        let wide = "é".repeat(100);
        assert_eq!(abridge(&wide), format!("{}… (200 bytes)", "é".repeat(80)));
        let marker = "^".repeat(huge.len() + 2);
        let message = format!(
            "TOML parse error at line 1, column 13\n  |\n1 | algorithm = \"{huge}\"\n  |             \
             {marker}\nunknown variant `{huge}`, expected `mdgps` or `pigps`\n"
        );
        let short = abridge_message(&message);
        assert!(short.len() < 1000, "{short}");
        assert_eq!(short.matches("(10485760 bytes)").count(), 2, "{short}");
        assert!(short.contains("expected `mdgps` or `pigps`"), "{short}");
        assert!(short.contains("algorithm = \"xxx"), "{short}");
    }
}
