//! The builder's refusals, and its specs against those of files written by
//! [`ControllerSpec::write`].

use super::*;
use crate::container::FormatError;
use crate::selftuning::spec::{Dims, FeedbackSpec, Matrices};
use crate::selftuning::{
    felms::FeLmsSpec, fxlms::FxLmsSpec, generalized_fir::GeneralizedFirSpec,
    laguerre::LaguerreSpec, mfxrls::MfxRlsSpec, tapped_delay::TappedDelaySpec,
};
use crate::ConfigError;

const DIMS: Dims = Dims {
    n_ref: 2,
    n_sens: 1,
    n_act: 1,
};

/// A section `[b0, b1, b2, 1, a1, a2]` with a pole at 0.5.
const SEC: [f64; 6] = [1.0, 0.2, 0.0, 1.0, -0.5, 0.0];

/// The spec read back from the file `spec` writes.
fn via_file(spec: &ControllerSpec) -> ControllerSpec {
    let mut w = Writer::new(KIND_CONTROLLER);
    spec.write(&mut w);
    let bytes = w.finish();
    ControllerSpec::read(&Container::parse_kind(&bytes, KIND_CONTROLLER).unwrap()).unwrap()
}

/// The controller-level entries of `spec` given to `b`.
fn common(b: &mut SpecBuilder, spec: &ControllerSpec) {
    let d = spec.dims;
    b.set_count("n_ref", d.n_ref as u64).unwrap();
    b.set_count("n_sens", d.n_sens as u64).unwrap();
    b.set_count("n_act", d.n_act as u64).unwrap();
    b.set_scalar("mu_bar", spec.mu_bar).unwrap();
    b.set_scalar("eps", spec.eps).unwrap();
}

fn tapped_fxlms() -> ControllerSpec {
    ControllerSpec {
        dims: DIMS,
        basis: BasisSpec::TappedDelay(TappedDelaySpec { taps: 3 }),
        update: UpdateSpec::FxLms(FxLmsSpec {
            n_sections: 1,
            sec_sos: SEC.to_vec(),
        }),
        feedback: None,
        mu_bar: 0.1,
        eps: 1e-3,
    }
}

fn laguerre_mfxrls() -> ControllerSpec {
    ControllerSpec {
        dims: DIMS,
        basis: BasisSpec::Laguerre(LaguerreSpec {
            pole: 0.6,
            order: 4,
        }),
        update: UpdateSpec::MfxRls(MfxRlsSpec {
            sec: FxLmsSpec {
                n_sections: 1,
                sec_sos: SEC.to_vec(),
            },
            forgetting: 0.999,
            p0: 100.0,
        }),
        feedback: Some(FeedbackSpec {
            fb_sos: vec![SEC],
            fb_gain: Some(vec![0.5]),
        }),
        mu_bar: 0.2,
        eps: 1e-2,
    }
}

fn paper() -> ControllerSpec {
    ControllerSpec::generalized_fir_felms(
        DIMS,
        vec![SEC],
        0.5,
        vec![SEC],
        vec![vec![SEC], vec![SEC, SEC], vec![]],
        Matrices {
            n_states: 1,
            a: vec![0.5],
            b: vec![1.0; 3],
            c: vec![1.0],
            d: vec![0.0; 3],
        },
        None,
        0.05,
        1e-6,
    )
}

#[test]
fn built_specs_equal_those_read_from_files() {
    let mut b = SpecBuilder::new();
    common(&mut b, &tapped_fxlms());
    b.set_text("basis", "tapped_delay").unwrap();
    b.set_text("update", "fxlms").unwrap();
    b.set_count("fir_taps", 3).unwrap();
    b.set_array("sec_sos", &[1, 1, 1, 6], &SEC).unwrap();
    assert_eq!(b.build().unwrap(), via_file(&tapped_fxlms()));
    assert_eq!(b.build().unwrap(), tapped_fxlms());

    let mut b = SpecBuilder::new();
    common(&mut b, &laguerre_mfxrls());
    b.set_text("basis", "laguerre").unwrap();
    b.set_text("update", "mfxrls").unwrap();
    b.set_scalar("laguerre_pole", 0.6).unwrap();
    b.set_count("laguerre_order", 4).unwrap();
    b.set_array("sec_sos", &[1, 1, 1, 6], &SEC).unwrap();
    b.set_scalar("rls_forgetting", 0.999).unwrap();
    b.set_scalar("rls_p0", 100.0).unwrap();
    b.set_array("fb_sos", &[1, 6], &SEC).unwrap();
    b.set_array("fb_gain", &[1, 1], &[0.5]).unwrap();
    assert_eq!(b.build().unwrap(), via_file(&laguerre_mfxrls()));

    // The defaults (generalized FIR, FeLMS) when basis and update are not given; list
    // items in order, an empty one included.
    let mut b = SpecBuilder::new();
    common(&mut b, &paper());
    b.set_array("h_sos", &[1, 6], &SEC).unwrap();
    b.set_scalar("beta", 0.5).unwrap();
    b.set_array("n_sos", &[1, 6], &SEC).unwrap();
    b.push_array_item("deriv_sos", &[1, 6], &SEC).unwrap();
    b.push_array_item("deriv_sos", &[2, 6], &[SEC, SEC].concat())
        .unwrap();
    b.push_array_item("deriv_sos", &[0, 6], &[]).unwrap();
    b.set_array("mix_a", &[1, 1], &[0.5]).unwrap();
    b.set_array("mix_b", &[1, 3], &[1.0; 3]).unwrap();
    b.set_array("mix_c", &[1, 1], &[1.0]).unwrap();
    b.set_array("mix_d", &[1, 3], &[0.0; 3]).unwrap();
    let built = b.build().unwrap();
    assert_eq!(built, via_file(&paper()));
    assert!(matches!(
        built.update,
        UpdateSpec::FeLms(FeLmsSpec { ref deriv_sos, .. }) if deriv_sos.len() == 3
    ));
    assert!(
        matches!(built.basis, BasisSpec::GeneralizedFir(GeneralizedFirSpec { beta, .. }) if beta == 0.5)
    );

    // Set again: replaced; a list started again: emptied.
    b.set_scalar("beta", 0.25).unwrap();
    assert!(
        matches!(b.build().unwrap().basis, BasisSpec::GeneralizedFir(GeneralizedFirSpec { beta, .. }) if beta == 0.25)
    );
    b.start_array_list("deriv_sos").unwrap();
    b.push_array_item("deriv_sos", &[1, 6], &SEC).unwrap();
    // One bank now: mix_b has three columns where it needs one.
    assert!(matches!(
        b.build(),
        Err(SpecError::Invalid(FormatError::WrongShape {
            name: "mix_b",
            ..
        }))
    ));
}

#[test]
fn an_unknown_name_is_refused_with_the_known_names() {
    let mut b = SpecBuilder::new();
    let e = b.set_scalar("h_soss", 1.0).unwrap_err();
    assert_eq!(
        e,
        SpecError::UnknownName {
            name: "h_soss".into()
        }
    );
    let msg = e.to_string();
    assert!(
        msg.starts_with("unknown argument \"h_soss\"; the controller takes n_ref, n_sens, n_act"),
        "{msg}"
    );
    assert!(
        msg.contains("fir_taps") && msg.contains("rls_p0") && !msg.contains('\n'),
        "{msg}"
    );
    assert_eq!(msg.matches("deriv_sos").count(), 1, "each name once: {msg}");
    assert_eq!(b, SpecBuilder::new(), "nothing recorded");
}

#[test]
fn a_value_of_another_kind_is_refused() {
    let mut b = SpecBuilder::new();
    let e = b.set_array("fir_taps", &[1], &[3.0]).unwrap_err();
    assert_eq!(
        e,
        SpecError::WrongKind {
            name: "fir_taps",
            kind: SpecKind::Count,
            given: SpecKind::Array
        }
    );
    assert_eq!(
        e.to_string(),
        "fir_taps is a count (a whole number), not an array"
    );
    assert!(b.set_count("mu_bar", 1).is_err());
    assert!(b.set_text("n_ref", "2").is_err());
    assert!(b.push_array_item("h_sos", &[1, 6], &SEC).is_err());
    assert!(b.set_array("deriv_sos", &[1, 6], &SEC).is_err());
    assert!(b.start_array_list("mix_a").is_err());
    // Values that do not fill their shape, or too many axes.
    let e = b.set_array("h_sos", &[2, 6], &SEC).unwrap_err();
    assert_eq!(e.to_string(), "h_sos: its shape calls for 12 values, got 6");
    let e = b.set_array("sec_sos", &[1, 1, 1, 1, 6], &SEC).unwrap_err();
    assert!(e.to_string().contains("at most 4"), "{e}");
    assert_eq!(b, SpecBuilder::new(), "nothing recorded");
}

#[test]
fn an_argument_of_another_algorithm_is_refused() {
    let mut b = SpecBuilder::new();
    common(&mut b, &tapped_fxlms());
    b.set_text("basis", "laguerre").unwrap();
    b.set_scalar("laguerre_pole", 0.5).unwrap();
    b.set_count("laguerre_order", 2).unwrap();
    b.set_count("fir_taps", 4).unwrap();
    let e = b.build().unwrap_err();
    assert_eq!(
        e.to_string(),
        "fir_taps is not an argument of basis=\"laguerre\" with update=\"felms\""
    );
    // Of the default basis's too: beta with the tapped delay.
    let mut b = SpecBuilder::new();
    common(&mut b, &tapped_fxlms());
    b.set_text("basis", "tapped_delay").unwrap();
    b.set_scalar("beta", 0.5).unwrap();
    assert!(matches!(
        b.build(),
        Err(SpecError::NotAnArgument {
            name: "beta",
            basis: "tapped_delay",
            update: "felms"
        })
    ));
}

#[test]
fn what_the_reader_refuses_is_refused_as_from_a_file() {
    // An unknown algorithm: the reader's message, with the names it knows.
    let mut b = SpecBuilder::new();
    common(&mut b, &tapped_fxlms());
    b.set_text("basis", "tapped_delay").unwrap();
    b.set_count("fir_taps", 3).unwrap();
    b.set_text("update", "rls").unwrap();
    let e = b.build().unwrap_err();
    assert!(matches!(
        e,
        SpecError::Invalid(FormatError::Config(ConfigError::UnknownName {
            what: "update",
            ..
        }))
    ));
    assert!(
        e.to_string().starts_with(
            "invalid controller: unknown update; this build knows \"felms\", \"fxlms\""
        ),
        "{e}"
    );
    // A missing entry, a count out of range, a wrong shape: the file's messages.
    let mut b = SpecBuilder::new();
    b.set_count("n_ref", 1).unwrap();
    assert_eq!(
        b.build().unwrap_err().to_string(),
        "entry \"n_sens\" is missing"
    );
    b.set_count("n_sens", u64::MAX).unwrap();
    let e = b.build().unwrap_err();
    assert!(
        matches!(
            e,
            SpecError::Invalid(FormatError::TooLarge { what: "n_sens", .. })
        ),
        "{e}"
    );
    let mut b = SpecBuilder::new();
    common(&mut b, &tapped_fxlms());
    b.set_text("basis", "tapped_delay").unwrap();
    b.set_text("update", "fxlms").unwrap();
    b.set_count("fir_taps", 3).unwrap();
    b.set_array("sec_sos", &[1, 6], &SEC).unwrap();
    assert!(matches!(
        b.build(),
        Err(SpecError::Invalid(FormatError::WrongShape {
            name: "sec_sos",
            ..
        }))
    ));
}

#[test]
fn every_entry_has_its_owner() {
    use crate::selftuning::spec::Owner;
    let owned: Vec<_> = ControllerSpec::fields_by_owner().collect();
    assert_eq!(owned.len(), ControllerSpec::fields().count());
    assert!(owned
        .iter()
        .zip(ControllerSpec::fields())
        .all(|((_, a), b)| a == &b));
    assert_eq!(owned[0], (Owner::Controller, &FIELDS[0]));
    assert!(owned.contains(&(Owner::Basis("tapped_delay"), &BasisSpec::FIELDS[1][0])));
    assert!(owned
        .iter()
        .any(|(o, f)| *o == Owner::Update("mfxrls") && f.name == "rls_p0"));
    assert_eq!(SpecKind::ArrayList.name(), "array list");
}
