"""The studio's shell: the viser app, the context panels receive, the sim and compute workers, the `studio` command, scene colours and the job rows."""
