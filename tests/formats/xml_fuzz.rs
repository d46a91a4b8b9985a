//! Fuzz-style robustness of the XML reader: random bytes and more than 10,000 mutations
//! (truncations, byte flips, unbalanced braces, deleted and duplicated spans) of small
//! generated files and a few of the shipped ones never panic; every failure is an error that
//! names the file. Models that still read must evaluate without panicking.

use crate::common;

use goniod::bsdf::klems::{KlemsBasis, KlemsMatrix, Ring};
use goniod::bsdf::ttree::{Prune, TensorTree, TreeOptions};
use goniod::bsdf::{Angles, Bsdf, Component, Hemisphere, Side};
use goniod::formats::xml::{self, Metadata, XmlBsdf};

/// The shared SplitMix64 stream (`next_u64`, `below`).
use goniod::rng::SplitMix64 as Rng;

fn small_files() -> Vec<String> {
    let tiny = KlemsBasis::from_rings(
        "tiny",
        vec![
            Ring {
                theta_min: 0.0,
                theta_max: 30.0,
                n_phi: 1,
            },
            Ring {
                theta_min: 30.0,
                theta_max: 60.0,
                n_phi: 4,
            },
            Ring {
                theta_min: 60.0,
                theta_max: 90.0,
                n_phi: 4,
            },
        ],
    )
    .unwrap();
    let f = |i: goniod::bsdf::Dir, o: goniod::bsdf::Dir| 0.1 + 0.2 * (i.z() * o.z()).abs();
    let klems: Vec<(Component, KlemsMatrix)> = [
        Component::new(Side::Front, Hemisphere::Reflection),
        Component::new(Side::Back, Hemisphere::Transmission),
    ]
    .into_iter()
    .map(|c| (c, KlemsMatrix::from_fn(&tiny, c, f)))
    .collect();
    let k = xml::to_string(&XmlBsdf::new_klems(&Metadata::default(), klems).unwrap());
    let opts = TreeOptions {
        log2_res: 2,
        supersample: false,
        prune: Prune::Percentile(50.0),
    };
    let c = Component::new(Side::Front, Hemisphere::Transmission);
    let t3 = TensorTree::from_fn_rank3(c, &opts, f).unwrap();
    let t4 = TensorTree::from_fn_rank4(c, &opts, f).unwrap();
    let t3 = xml::to_string(&XmlBsdf::new_ttree(&Metadata::default(), vec![(c, t3)]).unwrap());
    let t4 = xml::to_string(&XmlBsdf::new_ttree(&Metadata::default(), vec![(c, t4)]).unwrap());
    vec![k, t3, t4]
}

fn mutate(rng: &mut Rng, src: &[u8]) -> Vec<u8> {
    let mut v = src.to_vec();
    let n = 1 + rng.below(3);
    for _ in 0..n {
        let len = v.len();
        match rng.below(7) {
            0 => v.truncate(rng.below(len + 1)),
            1 => {
                if len > 0 {
                    let p = rng.below(len);
                    v[p] ^= 1 << rng.below(8);
                }
            }
            2 => {
                let p = rng.below(len + 1);
                v.insert(p, *b"{}<>,\"&".get(rng.below(7)).unwrap_or(&b'{'));
            }
            3 => {
                // Delete a brace or angle bracket.
                let idx: Vec<usize> = v
                    .iter()
                    .enumerate()
                    .filter(|(_, b)| matches!(b, b'{' | b'}' | b'<' | b'>'))
                    .map(|(i, _)| i)
                    .collect();
                if !idx.is_empty() {
                    v.remove(idx[rng.below(idx.len())]);
                }
            }
            4 => {
                let a = rng.below(len + 1);
                let b = (a + rng.below(64)).min(len);
                v.drain(a..b);
            }
            5 => {
                let a = rng.below(len + 1);
                let b = (a + rng.below(64)).min(len);
                let seg = v[a..b].to_vec();
                let p = rng.below(v.len() + 1);
                v.splice(p..p, seg);
            }
            _ => {
                // Replace a number-ish byte with something odd.
                if len > 0 {
                    let p = rng.below(len);
                    v[p] = *b"nN-e.9 \t\n\0\xff".get(rng.below(12)).unwrap_or(&b'x');
                }
            }
        }
    }
    v
}

fn exercise(bytes: &[u8], name: &str) -> bool {
    let text = String::from_utf8_lossy(bytes);
    match xml::read(&text, name) {
        Ok(m) => {
            for (a, b) in [(10.0, 20.0), (100.0, 200.0), (0.0, 0.0), (180.0, 0.0)] {
                for (c, d) in [(30.0, 40.0), (170.0, 350.0), (90.0, 0.0)] {
                    let v = m.eval(Angles::new(a, b).dir(), Angles::new(c, d).dir());
                    assert!(!v.is_nan(), "{name}: NaN from a model that read");
                }
                let _ = m.hemispherical(Angles::new(a, b).dir(), Hemisphere::Reflection);
            }
            true
        }
        Err(e) => {
            assert!(
                e.to_string().contains(name),
                "error does not name the file: {e}"
            );
            false
        }
    }
}

#[test]
fn random_bytes_never_panic() {
    let mut rng = Rng(1);
    for k in 0..2000 {
        let len = rng.below(600);
        let mut v: Vec<u8> = (0..len).map(|_| rng.next_u64() as u8).collect();
        if k % 2 == 0 {
            // Give half of them an XML-looking start.
            v.splice(0..0, b"<WindowElement><Optical><Layer>".iter().copied());
        }
        exercise(&v, "random.xml");
    }
}

#[test]
fn ten_thousand_mutations_of_small_files_never_panic() {
    let files = small_files();
    for f in &files {
        assert!(
            exercise(f.as_bytes(), "original.xml"),
            "generated file does not read"
        );
    }
    let mut rng = Rng(2);
    let (mut ok, mut err) = (0, 0);
    for k in 0..10_500 {
        let src = files[k % files.len()].as_bytes();
        let m = mutate(&mut rng, src);
        if exercise(&m, "mutant.xml") {
            ok += 1;
        } else {
            err += 1;
        }
    }
    // Both outcomes occur: the mutations are neither all harmless nor all fatal.
    assert!(ok > 100 && err > 1000, "ok {ok}, err {err}");
}

#[test]
fn a_few_mutations_of_the_shipped_files_never_panic() {
    let Some(dir) = common::shared_xml("a_few_mutations_of_the_shipped_files_never_panic") else {
        return;
    };
    let mut rng = Rng(3);
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "xml"))
        .collect();
    files.sort();
    for path in files {
        let bytes = std::fs::read(&path).unwrap();
        for _ in 0..3 {
            let m = mutate(&mut rng, &bytes);
            exercise(&m, "shipped-mutant.xml");
        }
        // A truncation in the middle of the data is always an error.
        let cut = &bytes[..bytes.len() / 2];
        assert!(!exercise(cut, "shipped-truncated.xml"));
    }
}
