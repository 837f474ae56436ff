//! `csp codegen`'s C99 output, compiled with the system C compiler, computes csp-core's actions.

use csp_core::arch::ArchKind;
use csp_host::bank::{Lang, codegen};
use csp_test_kit::{SplitMix, random_bank};
use std::io::Write;
use std::process::{Command, Stdio};

#[test]
fn generated_c_matches_csp_core() {
    let dir = std::env::temp_dir().join(format!("csp-codegen-c-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for (kind, seed) in [(ArchKind::Arranged0, 1u64), (ArchKind::Arranged1, 2)] {
        let bank = random_bank(kind, 5, 2, 4, 0.04, seed);
        let mut src = codegen(&bank, Lang::C);
        src.push_str(
            r#"
#include <stdio.h>
#include <string.h>
int main(void) {
    unsigned id; float obs[5]; float out[2] = {0.0f, 0.0f};
    while (scanf("%u %a %a %a %a %a", &id, &obs[0], &obs[1], &obs[2], &obs[3], &obs[4]) == 6) {
        int status = csp_act(id, obs, out);
        if (status != CSP_OK) { printf("status %d\n", status); continue; }
        uint32_t bits[2]; memcpy(bits, out, sizeof bits);
        printf("%08x %08x\n", (unsigned)bits[0], (unsigned)bits[1]);
    }
    return 0;
}
"#,
        );
        let c = dir.join("bank.c");
        std::fs::write(&c, src).unwrap();
        let exe = dir.join("bank");
        let status = Command::new("cc")
            .args([
                "-std=c99",
                "-O2",
                "-ffp-contract=off",
                "-Wall",
                "-Wextra",
                "-Werror",
                "-o",
            ])
            .arg(&exe)
            .arg(&c)
            .arg("-lm")
            .status()
            .expect("a C compiler (cc) is installed");
        assert!(status.success(), "generated C compiles without warnings");
        let mut r = SplitMix(99);
        let mut input = String::new();
        let mut cases = Vec::new();
        for i in 0..2000 {
            let id = 10 + (i % 5) as u32; // id 14 is unknown
            let mut obs: Vec<f32> = (0..5).map(|_| r.unit_f32() * 4.0 - 2.0).collect();
            // Every 7th case carries a hostile value: the checks must agree with csp-core too.
            if i % 7 == 3 {
                const HOSTILE: [f32; 5] = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 3e38, -1e37];
                obs[i % 5] = HOSTILE[(i / 7) % 5];
            }
            input.push_str(&format!("{id}"));
            for o in &obs {
                input.push_str(&format!(" {o:e}"));
            }
            input.push('\n');
            cases.push((id, obs));
        }
        let mut child = Command::new(&exe)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .unwrap();
        child
            .stdin
            .take()
            .unwrap()
            .write_all(input.as_bytes())
            .unwrap();
        let out = child.wait_with_output().unwrap();
        let text = String::from_utf8(out.stdout).unwrap();
        let mut worst = 0.0f32;
        let mut exact = 0;
        let mut compared = 0;
        for ((id, obs), line) in cases.iter().zip(text.lines()) {
            let p = match bank.select(*id) {
                Err(_) => {
                    assert_eq!(line, "status 1", "unknown context {id}");
                    continue;
                }
                Ok(p) => p,
            };
            let mut a = [0.0f32; 2];
            match p.act(obs, &mut a) {
                Err(csp_core::EvalError::NonFiniteObservation { .. }) => {
                    assert_eq!(line, "status 2", "{obs:?}");
                    continue;
                }
                Err(csp_core::EvalError::NonFiniteAction { .. }) => {
                    assert_eq!(line, "status 3", "{obs:?}");
                    continue;
                }
                Err(e) => panic!("{e:?}"),
                Ok(()) => {}
            }
            let got: Vec<f32> = line
                .split(' ')
                .map(|h| f32::from_bits(u32::from_str_radix(h, 16).unwrap()))
                .collect();
            for d in 0..2 {
                let err = (got[d] - a[d]).abs();
                worst = worst.max(err);
                exact += usize::from(got[d].to_bits() == a[d].to_bits());
                compared += 1;
            }
        }
        // glibc's float functions and the libm crate differ by an ulp now and then; deep
        // products amplify that a little. Measured worst case here: see the assertion message.
        assert!(worst <= 1e-5, "{kind:?}: worst |C - csp-core| = {worst}");
        eprintln!("{kind:?}: {exact} of {compared} C outputs bit-identical, worst diff {worst:e}");
        assert!(compared > 2500, "{compared} finite cases compared");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
