//! Blob round trips and rejection of corrupt or foreign bytes.

use csp_core::arch::{Arch, ArchKind};
use csp_core::bank::{ActionMap, Context, PolicyBank};
use csp_core::blob::{BlobError, FORMAT_VERSION, crc32};
use csp_test_kit::{SplitMix, random_net};

type Bank = PolicyBank<8, 2048>;

fn sample_bank() -> Bank {
    let arch = Arch::new(ArchKind::Arranged0, 4).unwrap();
    let mut rng = SplitMix(3);
    let mut bank = Bank::new(arch, 2).unwrap();
    for id in 0..4u32 {
        let a = random_net(&arch, &mut rng, 0.02, 1.0);
        let b = random_net(&arch, &mut rng, 0.02, 1.0);
        let mut values = heapless::Vec::new();
        values.push(id as f32 * 1.5).unwrap();
        values.push(0.25).unwrap();
        let maps = [
            ActionMap::UNIT,
            ActionMap {
                low: -2.0,
                high: 2.0,
            },
        ];
        bank.push_compiled(
            &arch,
            Context {
                id: 100 + id,
                values,
            },
            &[a.params(), b.params()],
            &maps,
        )
        .unwrap();
    }
    bank
}

fn encode(bank: &Bank) -> Vec<u8> {
    let mut buf = vec![0u8; bank.encoded_len_bound()];
    let n = bank.encode(&mut buf).unwrap();
    buf.truncate(n);
    buf
}

/// Rewrites the checksum so a payload edit reaches the record validation.
fn reseal(bytes: &mut [u8]) {
    let crc = crc32(&bytes[16..]);
    bytes[12..16].copy_from_slice(&crc.to_le_bytes());
}

#[test]
fn crc32_matches_zlib() {
    assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    assert_eq!(crc32(b""), 0);
}

#[test]
fn round_trip_is_exact() {
    let bank = sample_bank();
    let bytes = encode(&bank);
    assert!(bytes.len() <= bank.encoded_len_bound());
    let back = Bank::decode(&bytes).unwrap();
    assert_eq!(back.len(), bank.len());
    assert_eq!(back.pool_usage(), bank.pool_usage());
    assert_eq!(encode(&back), bytes, "re-encoding gives the same bytes");
    let mut rng = SplitMix(9);
    for (p, q) in bank.iter().zip(back.iter()) {
        assert_eq!(p.context(), q.context());
        for _ in 0..50 {
            let obs: Vec<f32> = (0..4).map(|_| rng.uniform_f32(-2.0, 2.0)).collect();
            let (mut a, mut b) = ([0.0f32; 2], [0.0f32; 2]);
            p.act(&obs, &mut a).unwrap();
            q.act(&obs, &mut b).unwrap();
            assert_eq!(a.map(f32::to_bits), b.map(f32::to_bits));
        }
    }
}

#[test]
fn frame_errors() {
    let bytes = encode(&sample_bank());
    assert_eq!(
        Bank::decode(&bytes[..10]).unwrap_err(),
        BlobError::Truncated
    );
    assert_eq!(
        Bank::decode(&bytes[..bytes.len() - 1]).unwrap_err(),
        BlobError::Truncated
    );
    let mut long = bytes.clone();
    long.push(0);
    assert_eq!(Bank::decode(&long).unwrap_err(), BlobError::TrailingBytes);
    let mut bad = bytes.clone();
    bad[0] = b'X';
    assert_eq!(Bank::decode(&bad).unwrap_err(), BlobError::BadMagic);
    assert_eq!(
        Bank::decode(b"{\"json\": true}").unwrap_err(),
        BlobError::BadMagic
    );
    let mut future = bytes.clone();
    future[4..6].copy_from_slice(&(FORMAT_VERSION + 1).to_le_bytes());
    assert_eq!(
        Bank::decode(&future).unwrap_err(),
        BlobError::UnsupportedVersion {
            found: FORMAT_VERSION + 1
        }
    );
    let mut flipped = bytes.clone();
    let last = flipped.len() - 1;
    flipped[last] ^= 0x10;
    assert_eq!(Bank::decode(&flipped).unwrap_err(), BlobError::Checksum);
}

#[test]
fn record_errors_behind_a_valid_checksum() {
    let bank = sample_bank();
    let bytes = encode(&bank);
    // Too small a bank for the blob: a capacity error, not a panic.
    assert!(matches!(
        PolicyBank::<2, 2048>::decode(&bytes),
        Err(BlobError::Capacity(csp_core::CapacityError::Policies))
    ));
    assert!(matches!(
        PolicyBank::<8, 4>::decode(&bytes),
        Err(BlobError::Capacity(csp_core::CapacityError::Pool))
    ));
    // Header: unknown architecture kind (first payload byte).
    let mut b = bytes.clone();
    b[16] = 42;
    reseal(&mut b);
    assert_eq!(Bank::decode(&b).unwrap_err(), BlobError::Malformed);
    // Header: observation size 0.
    let mut b = bytes.clone();
    b[17] = 0;
    reseal(&mut b);
    assert_eq!(Bank::decode(&b).unwrap_err(), BlobError::InvalidHeader);
    // A non-finite coefficient: the last four bytes are the last term's f32 coefficient.
    let mut b = bytes.clone();
    let n = b.len();
    b[n - 4..].copy_from_slice(&f32::NAN.to_le_bytes());
    reseal(&mut b);
    assert_eq!(Bank::decode(&b).unwrap_err(), BlobError::NonFinite);
}

#[test]
fn failed_decode_leaves_the_bank_empty_and_a_second_bank_serving() {
    let bytes = encode(&sample_bank());
    let mut serving = Bank::decode(&bytes).unwrap();
    let mut incoming = Bank::decode(&bytes).unwrap();
    let mut bad = bytes.clone();
    bad[20] ^= 0xFF;
    assert!(incoming.decode_into(&bad).is_err());
    assert!(incoming.is_empty());
    assert_eq!(serving.len(), 4);
    serving.decode_into(&bytes).unwrap();
    assert_eq!(serving.len(), 4);
}

#[test]
fn serving_bank_keeps_the_last_good_bank_through_bad_updates() {
    use csp_core::blob::ServingBank;
    let good = {
        let bank = sample_bank();
        let mut buf = vec![0u8; bank.encoded_len_bound()];
        let n = bank.encode(&mut buf).unwrap();
        buf.truncate(n);
        buf
    };
    let obs = [0.3f32, -0.2, 0.1, 0.05];
    let mut serving = Box::new(ServingBank::<8, 2048>::new());
    assert!(
        serving.bank().is_empty(),
        "nothing serves before the first update"
    );
    serving.update(&good).unwrap();
    let reference = |s: &ServingBank<8, 2048>| {
        let mut out = [0.0f32; 2];
        s.bank().select(101).unwrap().act(&obs, &mut out).unwrap();
        out.map(f32::to_bits)
    };
    let want = reference(&serving);
    let mut longer = good.clone();
    longer.extend_from_slice(&[0; 9]);
    let mut flipped = good.clone();
    flipped[40] ^= 0x10;
    let mut future = good.clone();
    future[4..6].copy_from_slice(&(FORMAT_VERSION + 1).to_le_bytes());
    for (bad, err) in [
        (&good[..good.len() - 3], BlobError::Truncated),
        (&longer[..], BlobError::TrailingBytes),
        (&flipped[..], BlobError::Checksum),
        (
            &future[..],
            BlobError::UnsupportedVersion {
                found: FORMAT_VERSION + 1,
            },
        ),
        (&b"not a bank at all"[..], BlobError::BadMagic),
    ] {
        assert_eq!(serving.update(bad), Err(err));
        assert_eq!(reference(&serving), want, "the last good bank still serves");
    }
    // A good update takes over (the same bank again: same actions, now from the other slot).
    serving.update(&good).unwrap();
    assert_eq!(reference(&serving), want);
}

#[test]
fn every_single_bit_error_is_rejected() {
    let bank = sample_bank();
    let mut buf = vec![0u8; bank.encoded_len_bound()];
    let n = bank.encode(&mut buf).unwrap();
    let good = &buf[..n];
    for bit in 0..n * 8 {
        let mut b = good.to_vec();
        b[bit / 8] ^= 1 << (bit % 8);
        assert!(Bank::decode(&b).is_err(), "flip of bit {bit} accepted");
    }
}

#[test]
fn duplicate_context_ids_are_rejected() {
    // Found by the payload fuzzer (fuzz/regressions/payload/duplicate-context-id.bin): a bank
    // with two policies for one context id decoded, and `select(id)` silently served the first.
    let payload = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../fuzz/regressions/payload/duplicate-context-id.bin"
    ))
    .unwrap();
    let mut blob = csp_core::blob::MAGIC.to_vec();
    blob.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    blob.extend_from_slice(&[0, 0]);
    blob.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    blob.extend_from_slice(&crc32(&payload).to_le_bytes());
    blob.extend_from_slice(&payload);
    assert_eq!(
        PolicyBank::<16, 1024>::decode(&blob).map(|_| ()),
        Err(BlobError::DuplicateContext)
    );
    // Building such a bank is refused too, and leaves the bank unchanged.
    let mut bank = sample_bank();
    let n = bank.len();
    let arch = Arch::new(ArchKind::Arranged0, 4).unwrap();
    let mut rng = SplitMix(9);
    let a = random_net(&arch, &mut rng, 0.02, 1.0);
    let b = random_net(&arch, &mut rng, 0.02, 1.0);
    let r = bank.push_compiled(
        &arch,
        Context {
            id: 100,
            values: heapless::Vec::new(),
        },
        &[a.params(), b.params()],
        &[ActionMap::UNIT, ActionMap::UNIT],
    );
    assert_eq!(r, Err(csp_core::CompileError::DuplicateContext));
    assert_eq!(bank.len(), n);
}
