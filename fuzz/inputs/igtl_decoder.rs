//! The OpenIGTLink decoder on arbitrary bytes, arriving in pieces: it
//! decodes, waits for more, or refuses; it never panics or buffers past its
//! limit.
//!
//! One input, as the fuzz target (`fuzz_targets/igtl_decoder.rs`) and the suite's
//! replay of the corpus (`tests/tests/suite/fuzz_corpus.rs`) both feed it.

/// Reads `data` as an untrusted peer or file would give it: a result or
/// an error, never a panic.
pub fn one(data: &[u8]) {
    let limit = 4096;
    let mut decoder = igtl::Decoder::new(igtl::Limits {
        max_body_bytes: limit,
    });
    // The first byte sets the piece size, the rest is the stream.
    let Some((&piece, stream)) = data.split_first() else {
        return;
    };
    for chunk in stream.chunks(usize::from(piece).max(1)) {
        decoder.extend(chunk);
        loop {
            match decoder.next_message() {
                Ok(Some(m)) => {
                    // What was decoded encodes again (unless it is of a type
                    // this codec passes on undecoded).
                    let mut out = Vec::new();
                    if !matches!(m.content, igtl::Content::Other { .. }) {
                        let _ = igtl::encode(&m, &mut out);
                    }
                }
                Ok(None) => break,
                Err(_) => return,
            }
        }
    }
    let _ = decoder.finish();
}
