# ScoutMap image: the fusion server, the scout agent and the simulated fleet (one image, three programs).
FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 MUJOCO_GL=egl
WORKDIR /app
COPY pyproject.toml README.md ./
COPY schemas ./schemas
COPY agent ./agent
COPY fusion_server ./fusion_server
COPY sim_fleet ./sim_fleet
COPY web ./web
RUN pip install --no-cache-dir .
EXPOSE 8000
CMD ["fusion-server", "--help"]
