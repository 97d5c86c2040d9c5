# One image for both services of docker-compose.yml: `mission-planner` and `mission-sim`.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    MAVLINK20=1

WORKDIR /app
COPY pyproject.toml README.md requirements.lock ./
COPY protocol ./protocol
COPY mission_planner ./mission_planner
COPY sim ./sim
# The versions the tests ran with (requirements.lock), eclipse-zenoh that of the router image.
RUN pip install --no-cache-dir -c requirements.lock . && useradd --create-home auvloc && mkdir -p /var/lib/auvloc \
    && chown auvloc /var/lib/auvloc
USER auvloc
