# The NT-ARS station software: one image for the dashboard (`station web`), the station services
# (`station serve`) and the one-shot user setup (`station users`). See docs/operations.md.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /opt/ntars/src
# the dependencies first, exactly as locked (every package with its hash), so a code change does not reinstall them
COPY requirements/lock.txt /tmp/lock.txt
RUN pip install --require-hashes -r /tmp/lock.txt && rm /tmp/lock.txt

COPY station station
COPY fixtures fixtures
COPY db db
COPY web web
# --no-deps: the locked dependencies are installed above (the build backend too); the dashboard's pages are
# package data of `web`
RUN pip install --no-deps --no-build-isolation . \
    && cd / && rm -rf /opt/ntars/src \
    && python -c 'import pathlib, web; assert (pathlib.Path(web.__file__).parent / "static/line.html").is_file()' \
    && station --version

# the recipes the station configs name (deploy/station-*.toml: /opt/ntars/recipes/...)
COPY recipes /opt/ntars/recipes

# non-root; the directories named volumes are mounted on exist here with this owner, so a fresh volume
# inherits it (data: the stations' local store, runs/ and in-flight journal; tokens: written by `init`)
RUN useradd --system --uid 10001 --user-group --home-dir /var/lib/ntars --create-home ntars \
    && mkdir -p /data /var/lib/ntars/tokens \
    && chown -R ntars:ntars /data /var/lib/ntars
USER ntars
WORKDIR /var/lib/ntars

EXPOSE 8080
ENTRYPOINT ["station"]
CMD ["--help"]
