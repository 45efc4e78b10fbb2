//! Mutation fuzzing of the parser: whatever bytes a user (or a broken editor) writes, loading
//! a config returns Ok or a ConfigError; it never panics. Deterministic (seeded), so a failure
//! reproduces; 20 000 cases from `config/paper.toml` and `config/sea.toml`.
use super::*;

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

const TOKENS: &[&str] = &[
    "nan",
    "inf",
    "-inf",
    "-1",
    "0",
    "1e308",
    "-1e-308",
    "99999999999999999999",
    "\"\"",
    "\"x\"",
    "[",
    "]",
    "[joint]",
    "[[joint]]",
    "=",
    "\n",
    "#",
    "true",
    "{",
    "}",
    "'",
    "\"\"\"",
    "1979-05-27",
    "0x10",
    "+",
    ".",
    "ks = 1",
    "[realtime]\ncontroller_priority = 120",
];

fn mutate(rng: &mut Rng, base: &str) -> String {
    let mut b: Vec<u8> = base.as_bytes().to_vec();
    for _ in 0..1 + rng.below(4) {
        let at = rng.below(b.len() + 1);
        match rng.below(5) {
            0 if !b.is_empty() => {
                let i = at.min(b.len() - 1);
                b[i] ^= 1 << rng.below(8); // bit flip (may make invalid UTF-8)
            }
            1 => b.truncate(at),
            2 => {
                let t = TOKENS[rng.below(TOKENS.len())].as_bytes();
                b.splice(at..at, t.iter().copied());
            }
            3 if !b.is_empty() => {
                let end = (at + rng.below(40)).min(b.len());
                b.drain(at.min(end)..end);
            }
            _ => {
                let other = rng.below(b.len().max(1));
                let end = (other + rng.below(30)).min(b.len());
                let chunk: Vec<u8> = b[other.min(end)..end].to_vec();
                b.splice(at.min(b.len())..at.min(b.len()), chunk);
            }
        }
    }
    String::from_utf8_lossy(&b).into_owned()
}

#[test]
fn mutated_configs_never_panic() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
    let bases = [
        std::fs::read_to_string(dir.join("paper.toml")).unwrap(),
        std::fs::read_to_string(dir.join("sea.toml")).unwrap(),
    ];
    let mut rng = Rng(0x5eed);
    let (mut ok, mut rejected) = (0, 0);
    for i in 0..20_000 {
        let text = mutate(&mut rng, &bases[i % 2]);
        match std::panic::catch_unwind(|| Config::from_toml_str(&text, "fuzz")) {
            Ok(Ok(_)) => ok += 1,
            Ok(Err(_)) => rejected += 1,
            Err(_) => panic!("case {i} panicked on:\n{text}"),
        }
    }
    // Both outcomes occur, so the mutations reach the validation as well as the parser.
    assert!(ok > 100 && rejected > 1000, "ok {ok}, rejected {rejected}");
}
