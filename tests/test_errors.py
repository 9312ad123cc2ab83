"""User-facing errors stay on one line and survive pickling."""

from __future__ import annotations

import pickle

from mbw.errors import ConfigError, InputError, UnsafePickleError, one_line


def test_quoted_exception_text_cannot_break_the_line() -> None:
    err = InputError("/data/zoo/CAM_1.pkl", "not a readable pickle (ValueError: could not convert '\x01\n')")
    msg = str(err)
    assert "\n" not in msg and "\x01" not in msg
    assert msg == "/data/zoo/CAM_1.pkl: not a readable pickle (ValueError: could not convert '\\x01\\n')"
    assert str(ConfigError("line one\r\nline two\tend")) == "line one\\r\\nline two\\tend"


def test_printable_text_is_kept_as_it_is() -> None:
    text = "/home/zoë/vidéos/猫/CAM_1.mp4: 3 frames, expected 300"
    assert one_line(text) == text


def test_input_errors_pickle_round_trip() -> None:
    for err in (InputError("a/b.csv", "bad row 3"), UnsafePickleError("x.pkl", "refused os.system"),
                InputError(None, "no path")):
        back = pickle.loads(pickle.dumps(err))
        assert type(back) is type(err) and str(back) == str(err) and back.path == err.path
