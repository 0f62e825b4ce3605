"""The recording reader under the recordings package's name: the code is
``sil_common.recording_reader``, where the labelling page (sil_tools, which this package depends
on) can import it too. Everything public there is public here."""
from sil_common.recording_reader import *  # noqa: F401,F403
from sil_common.recording_reader import __all__, main  # noqa: F401

if __name__ == "__main__":  # a quick look: python -m recordings.reader FILE.mcap
    raise SystemExit(main())
