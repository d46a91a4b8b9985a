//! Fuzz-style robustness of the pab-opto reader: random bytes and more than 10,000 mutations of
//! generated files (truncations, byte flips, inserted `#` and garbage lines, deleted and
//! duplicated lines, poisoned numbers) never panic. Every input either reads into a consistent
//! set or gives an error naming the file and a line that exists.
//!
//! A seeded loop rather than proptest: the mutations are specific to the format, the run is
//! deterministic, and it stays under a few seconds in debug builds.

use goniod::bsdf::geom::Side;
use goniod::formats::pabopto::{read, PabOpto, RawHandling, ReadOptions};

/// xorshift64*: deterministic, no extra crate.
struct Rng(u64);
impl Rng {
    fn u(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.u() % n.max(1) as u64) as usize
    }
    fn f(&mut self) -> f64 {
        (self.u() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// A few well-formed files of the kinds the reader knows.
fn base_files() -> Vec<Vec<u8>> {
    let mut rng = Rng(0x5EED);
    let mut files = Vec::new();
    let kinds = [
        "#sample_name \"fuzz DSF\"\n#format: theta phi DSF\n#upphi 90\n#intheta 30\n#inphi 0\n",
        "#sample_name \"fuzz XYZ\"\n#format: theta phi BSDF\n#colorimetry: CIE-XYZ\n#incident_angle 150 45\n",
        "#sample_name\t\"Mountain export\"\n#measured_at\t2024-05-01\n#format: theta phi [uA]\n\
         #intheta\t0\n#inphi\t0\n#upphi\t0\n#front_integral\t0.61\n#datapoints_in_file\t12345\n",
        "#format:theta phi BTDF\r\n#intheta 10\r\n#inphi 90\r\n",
    ];
    for (k, head) in kinds.iter().enumerate() {
        let mut t = head.to_string();
        for _ in 0..150 {
            let th = if k == 1 {
                95.0 + 80.0 * rng.f()
            } else {
                85.0 * rng.f()
            };
            let th = if k == 3 { 180.0 - th } else { th };
            let ph = 360.0 * rng.f();
            let v = rng.f() - 0.05;
            if k == 1 {
                t.push_str(&format!("{th} {ph} {} {v} {}\n", v * 0.9, v * 1.1));
            } else if k == 2 {
                t.push_str(&format!("{th}\t{ph}\t{v}\n"));
            } else if k == 3 {
                t.push_str(&format!("{th} {ph} {v}\r\n"));
            } else {
                t.push_str(&format!("{th} {ph} {v}\n"));
            }
        }
        files.push(t.into_bytes());
    }
    files
}

const GARBAGE: &[&[u8]] = &[
    b"#",
    b"#format: theta phi",
    b"#format: theta phi XYZ",
    b"#intheta",
    b"#intheta nan",
    b"#incident_angle 1e400 0",
    b"#colorimetry: CIE-XYZ",
    b"#colorimetry: RGB",
    b"#upphi -1e308",
    b"#front_integral 0",
    b"#datapoints_in_file 99999999999999999999999",
    b"1 2",
    b"1 2 3 4",
    b"NaN 0 1",
    b"0 0 inf",
    b"90 0 1",
    b"179 0 1",
    b"1e308 1e308 1e308",
    b"-0 -0 -0",
    b"\xff\xfe\x00 garbage",
    b"",
    b"   \t  ",
];

fn mutate(base: &[u8], rng: &mut Rng) -> Vec<u8> {
    let mut v = base.to_vec();
    let rounds = 1 + rng.below(3);
    for _ in 0..rounds {
        match rng.below(8) {
            0 => {
                let n = rng.below(v.len() + 1);
                v.truncate(n);
            }
            1 => {
                for _ in 0..1 + rng.below(4) {
                    if !v.is_empty() {
                        let k = rng.below(v.len());
                        v[k] = rng.u() as u8;
                    }
                }
            }
            2 | 3 => {
                // Insert a `#` or garbage line at a line boundary.
                let starts: Vec<usize> = std::iter::once(0)
                    .chain(
                        v.iter()
                            .enumerate()
                            .filter(|(_, b)| **b == b'\n')
                            .map(|(k, _)| k + 1),
                    )
                    .collect();
                let at = starts[rng.below(starts.len())];
                let mut line = GARBAGE[rng.below(GARBAGE.len())].to_vec();
                line.push(b'\n');
                v.splice(at..at, line);
            }
            4 => {
                // Delete a line.
                let lines: Vec<&[u8]> = v.split(|b| *b == b'\n').collect();
                if lines.len() > 1 {
                    let k = rng.below(lines.len());
                    let mut out = Vec::new();
                    for (n, l) in lines.iter().enumerate() {
                        if n != k {
                            out.extend_from_slice(l);
                            out.push(b'\n');
                        }
                    }
                    v = out;
                }
            }
            5 => {
                // Duplicate a header line to the end (a header line after the data).
                let lines: Vec<Vec<u8>> = v.split(|b| *b == b'\n').map(|l| l.to_vec()).collect();
                let l = lines[rng.below(lines.len())].clone();
                v.extend_from_slice(&l);
                v.push(b'\n');
            }
            6 => {
                // Replace a byte with a structural character.
                if !v.is_empty() {
                    let k = rng.below(v.len());
                    v[k] = *[
                        b'#', b'\n', b'\t', b' ', b'"', b'-', b'.', b'e', b':', b'\r',
                    ]
                    .get(rng.below(10))
                    .unwrap_or(&b'#');
                }
            }
            _ => {
                // Poison a number.
                let text = String::from_utf8_lossy(&v).into_owned();
                let words: Vec<&str> = text.split(' ').collect();
                if words.len() > 2 {
                    let k = rng.below(words.len());
                    let poison = ["nan", "-inf", "1e999", "0x10", "", "1..2", "+", "-0"];
                    let mut out = String::new();
                    for (n, w) in words.iter().enumerate() {
                        if n > 0 {
                            out.push(' ');
                        }
                        out.push_str(if n == k {
                            poison[rng.below(poison.len())]
                        } else {
                            w
                        });
                    }
                    v = out.into_bytes();
                }
            }
        }
    }
    v
}

fn options(rng: &mut Rng) -> ReadOptions {
    ReadOptions {
        flip: rng.below(2) == 1,
        raw: match rng.below(2) {
            0 => RawHandling::Reject,
            _ => RawHandling::Uncalibrated,
        },
    }
}

/// Checks what a successful read promises; an error must name the file and an existing line.
fn check(input: &[u8], opts: &ReadOptions) -> bool {
    let lines = input.split(|b| *b == b'\n').count() as u64;
    match read(input, "fuzz.txt", opts) {
        Ok(p) => {
            consistent(&p);
            true
        }
        Err(e) => {
            assert_eq!(e.file, "fuzz.txt");
            assert!(e.line <= lines, "error on line {} of {lines}: {e}", e.line);
            assert!(e.to_string().starts_with("fuzz.txt:"));
            false
        }
    }
}

fn consistent(p: &PabOpto) {
    assert!(!p.set.is_empty());
    assert_eq!(p.header.data_points, p.set.len());
    let det = p.set.component.detector();
    for s in &p.set.samples {
        assert!(s.value.is_finite(), "{:?}", s);
        let v = s.outgoing.vec();
        assert!(v.is_finite() && (v.length() - 1.0).abs() < 1e-9);
        // Samples lie on the detector side (z within rounding of the horizon allowed).
        match det {
            Side::Front => assert!(v.z > -1e-9, "{v:?} on a front detector"),
            Side::Back => assert!(v.z < 1e-9, "{v:?} on a back detector"),
        }
    }
    assert_eq!(
        p.set.incident.side(),
        p.set.component.source,
        "{:?}",
        p.set.incident
    );
}

#[test]
fn base_files_read() {
    let mut rng = Rng(1);
    for (k, f) in base_files().iter().enumerate() {
        let opts = ReadOptions {
            flip: false,
            raw: RawHandling::Uncalibrated,
        };
        assert!(check(f, &opts), "base file {k} did not read");
        let _ = rng.u();
    }
}

#[test]
fn mutations_never_panic() {
    let bases = base_files();
    let mut rng = Rng(0xC0FFEE);
    let (mut ok, mut failed) = (0usize, 0usize);
    for _ in 0..12_000 {
        let base = &bases[rng.below(bases.len())];
        let m = mutate(base, &mut rng);
        let opts = options(&mut rng);
        if check(&m, &opts) {
            ok += 1;
        } else {
            failed += 1;
        }
    }
    println!("12000 mutations: {ok} read, {failed} rejected with an error");
    // Both outcomes must occur, or the mutations are not exercising the reader.
    assert!(ok > 500 && failed > 500, "{ok} ok, {failed} errors");
}

#[test]
fn random_bytes_never_panic() {
    let mut rng = Rng(42);
    for n in 0..3_000 {
        let len = rng.below(400);
        let mut v: Vec<u8> = (0..len).map(|_| rng.u() as u8).collect();
        // Half of them start like a header so the parser gets past the first line.
        if n % 2 == 0 {
            let mut h = b"#format: theta phi DSF\n#intheta 0\n#inphi 0\n".to_vec();
            h.append(&mut v);
            v = h;
        }
        let opts = options(&mut rng);
        check(&v, &opts);
    }
}
