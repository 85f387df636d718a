"""The face pipeline's numba kernels are loaded when the pipeline is built, with the argument types
that frames give them: the first frames do not stall 0.5-1.5 s loading or compiling a kernel (in the
vision service a stalled first frame made an enrolment miss its frames)."""
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from tests.vision_frames import ORL

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = textwrap.dedent("""
    import json

    import numba
    from anchorbot.services.vision import eigenface, face_pipeline, face_verifier, skin_model
    from anchorbot.services.vision.face_model_file import load_face_model, load_face_verifier, load_skin_prior
    from anchorbot.services.vision.face_pipeline import FacePipeline, PipelineConfig
    from anchorbot.services.vision.skin_model import SkinSegmenter
    from tests.vision_frames import orl_frame

    kernels = {f"{mod.__name__}.{k}": v for mod in (eigenface, face_pipeline, face_verifier, skin_model)
               for k, v in vars(mod).items() if isinstance(v, numba.core.registry.CPUDispatcher)}
    spaces = load_face_model()
    locus, glob = load_skin_prior()
    pipe = FacePipeline(spaces["detect"], SkinSegmenter(locus, glob), config=PipelineConfig(preset="verified"),
                        verifier=load_face_verifier())
    built = {k: len(v.signatures) for k, v in kernels.items()}
    found = [len(pipe.process(orl_frame("s3", k), 0.0, 0.0, k)) for k in range(1, 4)]
    after = {k: len(v.signatures) for k, v in kernels.items()}
    print(json.dumps([found, sum(n > 0 for n in built.values()), sorted(k for k in kernels if after[k] != built[k])]))
""")


@pytest.mark.skipif(not ORL.is_dir(), reason=f"ORL faces not found at {ORL} (../shared/data)")
def test_kernels_are_loaded_at_build_with_the_types_frames_use():
    env = dict(os.environ, ANCHORBOT_KERNELS="jit")  # numba's dispatchers (compiled kernels: test_kernel_library)
    out = subprocess.run([sys.executable, "-c", SCRIPT], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    found, loaded_at_build, loaded_by_frames = json.loads(out.stdout.strip().splitlines()[-1])
    assert sum(found) >= 2                                  # the frames went through the verifier
    assert loaded_at_build >= 8
    assert loaded_by_frames == [], f"kernels first loaded by a frame: {loaded_by_frames}"
