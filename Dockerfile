# ScoutMap image: the fusion server (with the dashboard), the scout agent and the simulated fleet (one image,
# three programs; docker-compose.yml picks the program with `command`).
FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 MUJOCO_GL=egl
WORKDIR /src
COPY pyproject.toml setup.py README.md ./
COPY schemas ./schemas
COPY agent ./agent
COPY fusion_server ./fusion_server
COPY sim_fleet ./sim_fleet
COPY web ./web
# A plain (non-editable) install: the dashboard ships as package data (package scoutmap_web, from web/), so the
# sources are removed afterwards and the build fails here if the installed package lacks the dashboard. The
# ingest's compiled kernels (numba) are compiled into the image, so a container starts without a JIT pass.
RUN pip install --no-cache-dir . \
 && cd / && rm -rf /src \
 && python -c "from importlib.resources import files; d = files('scoutmap_web'); \
assert d.joinpath('index.html').is_file() and d.joinpath('js', 'api.js').is_file(), 'dashboard missing'" \
 && python -c "from fusion_server import kernels; kernels.warm()"
WORKDIR /app
EXPOSE 8000
CMD ["fusion-server", "--help"]
