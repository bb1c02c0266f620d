"""Protocol ``tongue_vowels``: bad input fails in one line, exit 2, no output folder.

The full protocol (three vowels, ~30-40 min on 2 shared cores) is a documented experiment: its
measured results are in docs/protocols/tongue.md.  A short run (one vowel, 0.1 s,
no calibration target) is marked slow.
"""

import pytest


def test_missing_data_folder(run_protocol, tmp_path):
    rc, err, out = run_protocol("tongue_vowels", f"model.data_dir='{tmp_path / 'nowhere'}'")
    assert rc == 2 and len(err) == 1 and "model.data_dir" in err[0] and not out.exists()


@pytest.mark.usefixtures("tongue_dir")
@pytest.mark.parametrize("sets, needle", [
    (("hill_i.GGX=0.1",), "unknown tongue muscle group"),
    (("hill_a.HG=1.5",), "out of its box"),
    (("dlm_start.GGP=2.0",), "out of its box"),
    (("lambda_box=[1.1, 1.5]",), "lambda_box"),
    (("vowels=['o']",), "unknown vowel"),
])
def test_bad_input_is_one_line_exit_2(run_protocol, sets, needle):
    rc, err, out = run_protocol("tongue_vowels", *sets)
    assert rc == 2 and len(err) == 1 and needle in err[0] and not out.exists()


@pytest.mark.usefixtures("tongue_dir")
@pytest.mark.slow
def test_short_run_writes_the_outputs(run_protocol):
    import pandas as pd

    rc, err, out = run_protocol("tongue_vowels", "vowels=['a']", "duration=0.1", "output_dt=0.05", "ramp_time=0.05",
                                 "calibration_tol=0.01", "write_vtu=true")
    assert rc in (0, 1)
    lm = pd.read_csv(out / "landmarks.csv")
    assert list(lm.columns[:7]) == ["model", "vowel", "time", "node", "dx", "dy", "dz"]
    assert set(lm.model) == {"hill", "dlm"} and set(lm.vowel) == {"a"}
    ct = pd.read_csv(out / "contours.csv")
    assert len(ct) == 2 * 3 * 27
    assert (out / "vowel_contours.png").is_file() and (out / "vtu" / "hill_a.pvd").is_file()
