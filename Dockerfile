# Minimal image until the deploy work lands: same install steps as scripts/bootstrap.sh.
FROM python:3.11-slim
WORKDIR /opt/icocal
COPY pyproject.toml README.md ./
COPY service ./service
RUN pip install --no-cache-dir .
RUN useradd --system --create-home icocal
USER icocal
ENTRYPOINT ["icocal"]
CMD ["--help"]
