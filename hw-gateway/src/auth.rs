//! Authentication of the robot link: the pre-shared key file and the frame tag
//! (`docs/robot-protocol.md`, "Authentication").
//!
//! Every frame ends in a 16-byte tag, HMAC-SHA256 under the pre-shared key of everything before
//! it, truncated; a frame counts only if its tag verifies. The CRC stays in front of the check
//! so that radio noise (`bad_crc`) and frames made without the key (`unauthenticated`) are told
//! apart in the counters. A key file holds one key or, during a rotation, two: the first signs,
//! either verifies.
//!
//! [`Auth::insecure_loopback`] is the explicit keyless mode (zero tags, nothing verified) for
//! tests and local experiments; it refuses any peer that is not a loopback address.

use anyhow::{Context, Result, bail};
use hmac::{Hmac, KeyInit, Mac};
use sha2::Sha256;
use std::ffi::OsString;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

/// Bytes of a key.
pub const KEY_LEN: usize = 32;
/// Bytes of the tag on every frame: the first 16 of the HMAC-SHA256 output.
pub const TAG_LEN: usize = 16;
/// Keys a key file may hold: the current one and, during a rotation, one more.
pub const MAX_KEYS: usize = 2;

type HmacSha256 = Hmac<Sha256>;

/// A 32-byte pre-shared key.
#[derive(Clone, PartialEq, Eq)]
pub struct Key([u8; KEY_LEN]);

impl std::fmt::Debug for Key {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Never print key material (reports and logs show configs).
        f.write_str("Key(..)")
    }
}

impl Key {
    pub fn from_bytes(bytes: [u8; KEY_LEN]) -> Self {
        Self(bytes)
    }

    /// A new random key from the operating system's generator.
    pub fn generate() -> Self {
        use rand::TryRngCore;
        let mut k = [0u8; KEY_LEN];
        rand::rngs::OsRng
            .try_fill_bytes(&mut k)
            .expect("the operating system's random number generator");
        Self(k)
    }

    /// The key as 64 lowercase hex digits (the key file's format).
    pub fn to_hex(&self) -> String {
        self.0.iter().map(|b| format!("{b:02x}")).collect()
    }

    /// 64 hex digits, nothing else (`u8::from_str_radix` alone would take `+f` for `0f`).
    fn from_hex(s: &str) -> Result<Self, String> {
        if let Some((i, c)) = s.char_indices().find(|(_, c)| !c.is_ascii_hexdigit()) {
            return Err(format!(
                "{c:?} at column {} is not a hex digit: expected 64 hex digits (a 32-byte key)",
                i + 1
            ));
        }
        if s.len() != 2 * KEY_LEN {
            return Err(format!(
                "{} characters, expected 64 hex digits (a 32-byte key)",
                s.len()
            ));
        }
        let digit = |b: u8| (b as char).to_digit(16).expect("a hex digit") as u8;
        let b = s.as_bytes();
        Ok(Self(std::array::from_fn(|i| {
            digit(b[2 * i]) << 4 | digit(b[2 * i + 1])
        })))
    }
}

/// Parses a key file's contents: exactly 32 raw bytes (`head -c 32 /dev/urandom`), or one or
/// two lines of 64 hex digits (`tt4-cluster keygen`; blank lines and `#` comments ignored).
pub fn parse_keys(bytes: &[u8]) -> Result<Vec<Key>, String> {
    if bytes.len() == KEY_LEN {
        let raw: [u8; KEY_LEN] = bytes.try_into().expect("32 bytes");
        return Ok(vec![Key(raw)]);
    }
    let text = std::str::from_utf8(bytes).map_err(|_| {
        format!(
            "{} bytes, not text: expected 32 raw bytes or lines of 64 hex digits",
            bytes.len()
        )
    })?;
    let mut keys = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let key = Key::from_hex(line).map_err(|e| format!("line {}: {e}", n + 1))?;
        keys.push(key);
    }
    match keys.len() {
        0 => Err("no key: expected 32 raw bytes or a line of 64 hex digits".into()),
        n if n > MAX_KEYS => Err(format!(
            "{n} keys: at most {MAX_KEYS} (the signing key, then the one being rotated out)"
        )),
        _ => Ok(keys),
    }
}

/// A key file is a few lines: anything longer is not one.
const MAX_KEY_FILE_LEN: u64 = 4096;

/// Reads a key file, refusing one that group or others may read or write, and anything but a
/// regular file (a FIFO or a device would block the read, or never end).
pub fn load_keys(path: &Path) -> Result<Vec<Key>> {
    let meta = std::fs::metadata(path).with_context(|| format!("key file {}", path.display()))?;
    if !meta.is_file() {
        bail!(
            "key file {}: not a regular file ({}); give the file `tt4-cluster keygen` wrote",
            path.display(),
            describe_type(&meta.file_type())
        );
    }
    if meta.len() > MAX_KEY_FILE_LEN {
        bail!(
            "key file {}: {} bytes; a key file holds one or two keys (32 raw bytes, or lines \
             of 64 hex digits)",
            path.display(),
            meta.len()
        );
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = meta.permissions().mode() & 0o777;
        if mode & 0o077 != 0 {
            bail!(
                "key file {}: mode {mode:03o} lets other users read or change the key; \
                 `chmod 600 {}`",
                path.display(),
                path.display()
            );
        }
    }
    #[cfg(not(unix))]
    let _ = meta;
    let bytes = std::fs::read(path).with_context(|| format!("key file {}", path.display()))?;
    parse_keys(&bytes).map_err(|e| anyhow::anyhow!("key file {}: {e}", path.display()))
}

fn describe_type(t: &std::fs::FileType) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_fifo() {
            return "a FIFO";
        }
        if t.is_socket() {
            return "a socket";
        }
        if t.is_char_device() || t.is_block_device() {
            return "a device";
        }
    }
    if t.is_dir() {
        "a directory"
    } else {
        "not a file"
    }
}

/// Writes a new random key to `path` (hex, mode 600); refuses to overwrite a file.
pub fn write_new_key(path: &Path) -> Result<Key> {
    use std::io::Write;
    let key = Key::generate();
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create_new(true);
    #[cfg(unix)]
    std::os::unix::fs::OpenOptionsExt::mode(&mut options, 0o600);
    let mut f = options
        .open(path)
        .with_context(|| format!("creating key file {}", path.display()))?;
    writeln!(f, "{}", key.to_hex()).with_context(|| format!("writing {}", path.display()))?;
    Ok(key)
}

/// How one end of the link seals and checks frames.
#[derive(Clone)]
pub enum Auth {
    /// HMAC-SHA256 under the first key seals; any of the keys verifies.
    Keyed(Vec<HmacSha256>),
    /// No key: tags are zero and not checked. Only on loopback ([`Auth::insecure_loopback`]).
    Insecure,
}

impl std::fmt::Debug for Auth {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl Auth {
    /// Authentication with `keys` (at least one: the first signs).
    pub fn keyed(keys: &[Key]) -> Self {
        assert!(!keys.is_empty(), "a keyed link needs a key");
        // The key's inner and outer pads are hashed once here, not per frame.
        let macs = keys
            .iter()
            .map(|k| HmacSha256::new_from_slice(&k.0).expect("HMAC takes any key length"))
            .collect();
        Self::Keyed(macs)
    }

    /// The keyless mode, allowed only when `peer` is a loopback address: nothing outside this
    /// machine can then reach the link.
    pub fn insecure_loopback(peer: SocketAddr) -> Result<Self> {
        if !peer.ip().is_loopback() {
            bail!(
                "{peer} is not a loopback address: the robot link needs --key FILE \
                 (--insecure-no-key is for loopback only)"
            );
        }
        Ok(Self::Insecure)
    }

    pub fn is_keyed(&self) -> bool {
        matches!(self, Self::Keyed(_))
    }

    /// `hmac-sha256` or `none`, for reports.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Keyed(_) => "hmac-sha256",
            Self::Insecure => "none",
        }
    }

    /// The tag of `body` (zero without a key).
    pub fn tag(&self, body: &[u8]) -> [u8; TAG_LEN] {
        let mut tag = [0u8; TAG_LEN];
        if let Self::Keyed(macs) = self {
            let mut mac = macs[0].clone();
            mac.update(body);
            tag.copy_from_slice(&mac.finalize().into_bytes()[..TAG_LEN]);
        }
        tag
    }

    /// Whether `tag` authenticates `body` under any key (in constant time per key); always
    /// true without a key.
    pub fn verify(&self, body: &[u8], tag: &[u8]) -> bool {
        match self {
            Self::Keyed(macs) => macs.iter().any(|m| {
                let mut mac = m.clone();
                mac.update(body);
                mac.verify_truncated_left(tag).is_ok()
            }),
            Self::Insecure => true,
        }
    }
}

/// Where a command gets its link authentication: `--key FILE` or `--insecure-no-key`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum KeySource {
    File(PathBuf),
    InsecureLoopback,
}

impl KeySource {
    /// From the two command-line flags; exactly one must be given.
    pub fn from_flags(key: Option<PathBuf>, insecure_no_key: bool) -> Result<Self> {
        match (key, insecure_no_key) {
            (Some(_), true) => bail!("--key and --insecure-no-key exclude each other"),
            (Some(p), false) => Ok(Self::File(p)),
            (None, true) => Ok(Self::InsecureLoopback),
            (None, false) => bail!(
                "the robot link is authenticated: give --key FILE (see `tt4-cluster keygen`), \
                 or --insecure-no-key on loopback"
            ),
        }
    }

    /// The authentication for a link to (or listening on) `peer`.
    pub fn resolve(&self, peer: SocketAddr) -> Result<Auth> {
        match self {
            Self::File(p) => Ok(Auth::keyed(&load_keys(p)?)),
            Self::InsecureLoopback => Auth::insecure_loopback(peer),
        }
    }

    /// The flags that say this on a command line.
    pub fn args(&self) -> Vec<OsString> {
        match self {
            Self::File(p) => vec!["--key".into(), p.as_os_str().to_owned()],
            Self::InsecureLoopback => vec!["--insecure-no-key".into()],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hmac_sha256_matches_rfc_4231_test_case_2() {
        // Key "Jefe", data "what do ya want for nothing?": the tag is the first 16 bytes.
        let mac = HmacSha256::new_from_slice(b"Jefe").unwrap();
        let auth = Auth::Keyed(vec![mac]);
        let tag = auth.tag(b"what do ya want for nothing?");
        let hex: String = tag.iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(hex, "5bdcc146bf60754e6a042426089575c7");
        assert!(auth.verify(b"what do ya want for nothing?", &tag));
        assert!(!auth.verify(b"what do ya want for nothing!", &tag));
    }

    #[test]
    fn either_key_of_a_rotation_verifies_and_the_first_signs() {
        let (a, b) = (Key::from_bytes([1; 32]), Key::from_bytes([2; 32]));
        let both = Auth::keyed(&[a.clone(), b.clone()]);
        let only_a = Auth::keyed(&[a]);
        let only_b = Auth::keyed(std::slice::from_ref(&b));
        let body = b"frame";
        assert_eq!(both.tag(body), only_a.tag(body));
        assert!(both.verify(body, &only_b.tag(body)));
        assert!(!only_b.verify(body, &only_a.tag(body)));
        assert!(!only_a.verify(body, &[0; TAG_LEN]));
        assert!(Auth::Insecure.verify(body, &[0; TAG_LEN]));
        assert_eq!(Auth::Insecure.tag(body), [0; TAG_LEN]);
    }

    #[test]
    fn key_files_parse_raw_or_hex_and_say_what_is_wrong() {
        let k = Key::from_bytes(std::array::from_fn(|i| i as u8));
        assert_eq!(
            parse_keys(&[7; 32]).unwrap(),
            vec![Key::from_bytes([7; 32])]
        );
        let text = format!("# rotation\n{}\n\n{}\n", k.to_hex(), "ab".repeat(32));
        assert_eq!(parse_keys(text.as_bytes()).unwrap().len(), 2);
        assert_eq!(parse_keys(k.to_hex().as_bytes()).unwrap(), vec![k.clone()]);
        let short = parse_keys(b"abcd\n").unwrap_err();
        assert!(short.contains("64 hex digits"), "{short}");
        let not_hex = parse_keys("zz".repeat(32).as_bytes()).unwrap_err();
        assert!(not_hex.contains("line 1"), "{not_hex}");
        // Signs are not hex digits, though `u8::from_str_radix` takes "+f".
        for signed in ["+f".repeat(32), format!("+{}", &"0f".repeat(32)[1..])] {
            let e = parse_keys(signed.as_bytes()).unwrap_err();
            assert!(e.contains("'+' at column 1 is not a hex digit"), "{e}");
        }
        let e = parse_keys(format!("{}-1\n", &k.to_hex()[..62]).as_bytes()).unwrap_err();
        assert!(e.contains("'-' at column 63"), "{e}");
        let three = format!("{0}\n{0}\n{0}\n", k.to_hex());
        assert!(
            parse_keys(three.as_bytes())
                .unwrap_err()
                .contains("at most 2")
        );
        assert!(parse_keys(&[0xff; 31]).unwrap_err().contains("not text"));
        assert!(parse_keys(b"\n# nothing\n").unwrap_err().contains("no key"));
        assert_eq!(format!("{k:?}"), "Key(..)");
    }

    #[test]
    fn key_files_are_private_and_never_overwritten() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("robot.key");
        let key = write_new_key(&path).unwrap();
        assert_eq!(load_keys(&path).unwrap(), vec![key]);
        assert!(write_new_key(&path).is_err(), "overwrote a key");
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(&path).unwrap().permissions().mode();
            assert_eq!(mode & 0o777, 0o600);
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
            let e = format!("{:#}", load_keys(&path).unwrap_err());
            assert!(e.contains("robot.key") && e.contains("chmod 600"), "{e}");
        }
        let missing = format!("{:#}", load_keys(&dir.path().join("none")).unwrap_err());
        assert!(missing.contains("none"), "{missing}");
    }

    #[cfg(unix)]
    #[test]
    fn a_key_file_that_is_not_a_regular_file_is_refused_without_reading_it() {
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("robot.key");
        let made = std::process::Command::new("mkfifo")
            .args(["-m", "600"])
            .arg(&fifo)
            .status()
            .unwrap();
        assert!(made.success());
        // A read would block for a writer that never comes: the refusal must come first.
        let (tx, rx) = std::sync::mpsc::channel();
        let path = fifo.clone();
        std::thread::spawn(move || tx.send(format!("{:#}", load_keys(&path).unwrap_err())));
        let e = rx
            .recv_timeout(std::time::Duration::from_secs(5))
            .expect("load_keys blocked on a FIFO");
        assert!(
            e.contains("robot.key") && e.contains("not a regular file (a FIFO)"),
            "{e}"
        );
        let e = format!("{:#}", load_keys(dir.path()).unwrap_err());
        assert!(e.contains("a directory"), "{e}");
        let big = dir.path().join("big.key");
        std::fs::write(&big, vec![b'#'; 5000]).unwrap();
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&big, std::fs::Permissions::from_mode(0o600)).unwrap();
        let e = format!("{:#}", load_keys(&big).unwrap_err());
        assert!(e.contains("5000 bytes"), "{e}");
    }

    #[test]
    fn the_keyless_mode_is_for_loopback_only() {
        assert!(Auth::insecure_loopback("127.0.0.1:9000".parse().unwrap()).is_ok());
        assert!(Auth::insecure_loopback("[::1]:9000".parse().unwrap()).is_ok());
        let e = Auth::insecure_loopback("192.168.1.20:9000".parse().unwrap()).unwrap_err();
        assert!(format!("{e}").contains("--key"), "{e}");
        assert!(KeySource::from_flags(None, false).is_err());
        assert!(KeySource::from_flags(Some("k".into()), true).is_err());
        assert_eq!(
            KeySource::from_flags(None, true).unwrap().args(),
            vec![OsString::from("--insecure-no-key")]
        );
    }
}
