//! The state-space ABI, the error messages and the handle checks.

use super::*;

#[test]
fn round_trip_and_errors() {
    let mut st = -1;
    // SAFETY: all arrays have the lengths the dimensions call for.
    unsafe {
        let h = hm_ss_create(1, 1, 1, &0.5, &1.0, &2.0, &0.0, &mut st);
        assert_eq!(st, HM_OK);
        let mut y = 0.0;
        assert_eq!(hm_ss_step(h, &1.0, &mut y), HM_OK);
        assert_eq!(y, 0.0);
        assert_eq!(hm_ss_step(h, &0.0, &mut y), HM_OK);
        assert_eq!(y, 2.0);
        assert_eq!(hm_ss_step(h, &f64::NAN, &mut y), HM_ERR_NONFINITE);
        assert_eq!(hm_ss_step(h, ptr::null(), &mut y), HM_ERR_NULL);
        assert_eq!(hm_ss_step(ptr::null_mut(), &0.0, &mut y), HM_ERR_NULL);
        assert_eq!(hm_ss_step(h, &0.0, &mut y), HM_OK);
        assert_eq!(y, 1.0, "state survived the rejected calls");
        assert_eq!(hm_ss_reset(h), HM_OK);
        hm_ss_destroy(h);

        let h = hm_ss_create(1, 1, 1, &f64::INFINITY, &1.0, &2.0, &0.0, &mut st);
        assert!(h.is_null());
        assert_eq!(st, HM_ERR_NONFINITE);
        let h = hm_ss_create(
            usize::MAX,
            0,
            0,
            &0.0,
            ptr::null(),
            ptr::null(),
            ptr::null(),
            &mut st,
        );
        assert!(h.is_null());
        assert_eq!(st, HM_ERR_DIMENSION);
        // Pure gain: no state arrays needed.
        let h = hm_ss_create(
            0,
            1,
            1,
            ptr::null(),
            ptr::null(),
            ptr::null(),
            &3.0,
            ptr::null_mut(),
        );
        let mut y = 0.0;
        assert_eq!(hm_ss_step(h, &2.0, &mut y), HM_OK);
        assert_eq!(y, 6.0);
        hm_ss_destroy(h);
    }
}

fn last_error() -> String {
    LAST_ERROR.with(|e| e.borrow().clone())
}

/// Every failing `hm_ss_*` call replaces the previous message with its own.
#[test]
fn every_failure_sets_its_own_message() {
    let mut st = -1;
    let stale = || {
        fail(HM_ERR_IO, "stale");
    };
    // SAFETY: all arrays have the lengths the dimensions call for, or are NULL.
    unsafe {
        let h = hm_ss_create(1, 1, 1, &0.5, &1.0, &2.0, &0.0, &mut st);
        let mut y = 0.0;
        type Call = Box<dyn Fn() -> i32>;
        let cases: [(&str, Call, i32, &str); 8] = [
            (
                "create, NULL b",
                Box::new(|| {
                    let mut st = -1;
                    hm_ss_create(1, 1, 1, &0.5, ptr::null(), &2.0, &0.0, &mut st);
                    st
                }),
                HM_ERR_NULL,
                "b (n_states x n_inputs) is NULL but must point to 1 x 1 = 1 doubles",
            ),
            (
                "create, NaN a",
                Box::new(|| {
                    let mut st = -1;
                    hm_ss_create(1, 1, 1, &f64::NAN, &1.0, &2.0, &0.0, &mut st);
                    st
                }),
                HM_ERR_NONFINITE,
                "a[0] (row-major) is not finite",
            ),
            (
                "create, overflow",
                Box::new(|| {
                    let mut st = -1;
                    let z = ptr::null();
                    hm_ss_create(usize::MAX, 0, 0, z, z, z, z, &mut st);
                    st
                }),
                HM_ERR_DIMENSION,
                "more than fit in memory",
            ),
            (
                "step, NULL handle",
                Box::new(|| hm_ss_step(ptr::null_mut(), &0.0, ptr::null_mut())),
                HM_ERR_NULL,
                "state-space handle is NULL",
            ),
            (
                "step, NULL u",
                Box::new(move || hm_ss_step(h, ptr::null(), &mut 0.0)),
                HM_ERR_NULL,
                "u is NULL but must point to 1 doubles",
            ),
            (
                "step, NULL y",
                Box::new(move || hm_ss_step(h, &0.0, ptr::null_mut())),
                HM_ERR_NULL,
                "y is NULL but must point to 1 doubles",
            ),
            (
                "step, inf u",
                Box::new(move || hm_ss_step(h, &f64::INFINITY, &mut 0.0)),
                HM_ERR_NONFINITE,
                "u[0] (row-major) is not finite; the state and y are unchanged",
            ),
            (
                "reset, NULL",
                Box::new(|| hm_ss_reset(ptr::null_mut())),
                HM_ERR_NULL,
                "state-space handle is NULL",
            ),
        ];
        for (what, call, want, msg) in cases {
            stale();
            assert_eq!(call(), want, "{what}");
            let got = last_error();
            assert!(got != "stale" && got.contains(msg), "{what}: {got:?}");
        }
        assert_eq!(hm_ss_step(h, &1.0, &mut y), HM_OK);
        assert_eq!(hm_ss_destroy(h), HM_OK);
    }
}

/// A handle type of its own, to stand for a foreign handle.
struct Other(#[allow(dead_code)] u64);

impl Handle for Other {
    const MAGIC: u64 = u64::from_le_bytes(*b"hm:test1");
    const WHAT: &'static str = "test";
}

#[test]
fn destroyed_double_destroyed_and_foreign_handles_are_refused() {
    let mut st = -1;
    // SAFETY: the handles passed after their destroy have not been reused: no handle
    // of their type is made in between (what HM_ERR_HANDLE documents as detectable).
    unsafe {
        let h = hm_ss_create(1, 1, 1, &0.5, &1.0, &2.0, &0.0, &mut st);
        assert_eq!(hm_ss_destroy(h), HM_OK);
        let mut y = 0.0;
        assert_eq!(hm_ss_step(h, &1.0, &mut y), HM_ERR_HANDLE);
        assert!(last_error().starts_with("not a live state-space handle"));
        assert_eq!(hm_ss_reset(h), HM_ERR_HANDLE);
        assert_eq!(hm_ss_destroy(h), HM_ERR_HANDLE);
        assert_eq!(hm_ss_destroy(ptr::null_mut()), HM_OK);

        let other = create_handle(&mut st, || Ok(Other(7)));
        assert_eq!(st, HM_OK);
        assert_eq!(handle_ref(other).map(|o| o.0), Ok(7));
        let foreign = other.cast::<HmStateSpace>();
        assert_eq!(hm_ss_step(foreign, &1.0, &mut y), HM_ERR_HANDLE);
        assert_eq!(hm_ss_destroy(foreign), HM_ERR_HANDLE);
        assert_eq!(
            handle_ref(other).map(|o| o.0),
            Ok(7),
            "survived the refusals"
        );
        assert_eq!(destroy_handle(other), HM_OK);

        // Not a handle at all: zeros, and a misaligned pointer.
        let mut zeros = [0u64; 8];
        let fake = zeros.as_mut_ptr().cast::<HmStateSpace>();
        assert_eq!(hm_ss_step(fake, &1.0, &mut y), HM_ERR_HANDLE);
        let odd = zeros
            .as_mut_ptr()
            .cast::<u8>()
            .wrapping_add(1)
            .cast::<HmStateSpace>();
        assert_eq!(hm_ss_step(odd, &1.0, &mut y), HM_ERR_HANDLE);
        assert_eq!(zeros, [0; 8], "nothing written through a refused handle");
        assert_eq!(y, 0.0);
    }
}

#[test]
fn version_is_the_crate_version() {
    // SAFETY: hm_version returns a static NUL-terminated string.
    let v = unsafe { std::ffi::CStr::from_ptr(hm_version()) };
    assert_eq!(v.to_str().unwrap(), env!("CARGO_PKG_VERSION"));
}
