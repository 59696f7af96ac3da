//! The spec builder ABI against the core: a Laguerre MFxRLS controller built from C calls
//! steps bit for bit as the same spec's controller file, and the refusals.

use hardmount_core::{
    selftuning::{basis::BasisSpec, update::UpdateSpec},
    selftuning::{fxlms::FxLmsSpec, laguerre::LaguerreSpec, mfxrls::MfxRlsSpec},
    Dims, GuardConfig,
};

use super::*;
use crate::{hm_controller_create_from_bytes, hm_controller_destroy, hm_controller_step};

const SEC: [f64; 6] = [1.0, 0.5, 0.0, 1.0, -0.5, 0.0];

fn last_error() -> String {
    let mut buf = vec![0u8; 1024];
    // SAFETY: `buf` holds 1024 writable bytes.
    unsafe { crate::hm_last_error(buf.as_mut_ptr().cast(), buf.len()) };
    let n = buf.iter().position(|&b| b == 0).unwrap_or(0);
    String::from_utf8_lossy(&buf[..n]).into_owned()
}

#[test]
fn a_built_controller_steps_as_its_file() {
    let spec = ControllerSpec {
        dims: Dims {
            n_ref: 1,
            n_sens: 1,
            n_act: 1,
        },
        basis: BasisSpec::Laguerre(LaguerreSpec {
            pole: 0.5,
            order: 3,
        }),
        update: UpdateSpec::MfxRls(MfxRlsSpec {
            sec: FxLmsSpec {
                n_sections: 1,
                sec_sos: SEC.to_vec(),
            },
            forgetting: 0.999,
            p0: 100.0,
        }),
        feedback: None,
        mu_bar: 0.5,
        eps: 1e-2,
    };
    let w0 = [0.1, -0.2, 0.05];
    let file = Controller::new(spec, GuardConfig::default(), Some(&w0), Some(1e3))
        .unwrap()
        .to_bytes();
    // SAFETY: every pointer below is valid for the lengths given.
    unsafe {
        let mut s = std::ptr::null_mut();
        assert_eq!(hm_spec_create(&mut s), HM_OK);
        for (name, n) in [
            (c"n_ref", 1),
            (c"n_sens", 1),
            (c"n_act", 1),
            (c"laguerre_order", 3),
        ] {
            assert_eq!(hm_spec_set_count(s, name.as_ptr(), n), HM_OK);
        }
        for (name, v) in [
            (c"mu_bar", 0.5),
            (c"eps", 1e-2),
            (c"laguerre_pole", 0.5),
            (c"rls_forgetting", 0.999),
            (c"rls_p0", 100.0),
        ] {
            assert_eq!(hm_spec_set_scalar(s, name.as_ptr(), v), HM_OK);
        }
        assert_eq!(
            hm_spec_set_text(s, c"basis".as_ptr(), c"laguerre".as_ptr()),
            HM_OK
        );
        assert_eq!(
            hm_spec_set_text(s, c"update".as_ptr(), c"mfxrls".as_ptr()),
            HM_OK
        );
        let shape = [1usize, 1, 1, 6];
        let sec = c"sec_sos".as_ptr();
        assert_eq!(
            hm_spec_set_array_nd(s, sec, SEC.as_ptr(), shape.as_ptr(), 4),
            HM_OK
        );

        // Refusals leave the spec as it was.
        assert_eq!(
            hm_spec_set_count(s, c"fir_tap".as_ptr(), 4),
            HM_ERR_ARGUMENT
        );
        assert!(
            last_error().starts_with("unknown argument \"fir_tap\""),
            "{}",
            last_error()
        );
        assert_eq!(
            hm_spec_set_scalar(s, c"laguerre_order".as_ptr(), 3.0),
            HM_ERR_ARGUMENT
        );
        assert!(
            last_error().contains("laguerre_order is a count"),
            "{}",
            last_error()
        );
        assert_eq!(
            hm_spec_push_array(s, sec, SEC.as_ptr(), 1, 6),
            HM_ERR_ARGUMENT
        );
        assert_eq!(hm_spec_set_count(s, std::ptr::null(), 4), HM_ERR_NULL);

        let mut a = std::ptr::null_mut();
        assert_eq!(
            hm_spec_build_controller(s, std::ptr::null(), w0.as_ptr(), 3, 1e3, &mut a),
            HM_OK
        );
        let mut st = -1;
        let b = hm_controller_create_from_bytes(file.as_ptr(), file.len(), &mut st);
        assert_eq!(st, HM_OK, "{}", last_error());
        for k in 0..300 {
            let (x, y) = ((k as f64 * 0.37).sin(), (k as f64 * 0.11).cos());
            let (mut u, mut v) = (0.0, 0.0);
            assert_eq!(hm_controller_step(a, &x, &y, &mut u), HM_OK);
            assert_eq!(hm_controller_step(b, &x, &y, &mut v), HM_OK);
            assert!(
                u.is_finite() && u.to_bits() == v.to_bits(),
                "sample {k}: {u} vs {v}"
            );
        }
        hm_controller_destroy(a);
        hm_controller_destroy(b);

        // An argument of a basis not chosen is refused when built; nothing is made.
        assert_eq!(
            hm_spec_set_text(s, c"basis".as_ptr(), c"tapped_delay".as_ptr()),
            HM_OK
        );
        assert_eq!(hm_spec_set_count(s, c"fir_taps".as_ptr(), 2), HM_OK);
        let mut c = std::ptr::null_mut();
        assert_eq!(
            hm_spec_build_controller(s, std::ptr::null(), std::ptr::null(), 0, 0.0, &mut c),
            HM_ERR_ARGUMENT
        );
        assert!(c.is_null());
        assert_eq!(
            last_error(),
            "laguerre_order is not an argument of basis=\"tapped_delay\" with update=\"mfxrls\""
        );
        assert_eq!(hm_spec_destroy(s), HM_OK);
        assert_eq!(hm_spec_destroy(s), crate::HM_ERR_HANDLE);
    }
}
