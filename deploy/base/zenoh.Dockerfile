# A stand-in for the eclipse/zenoh router image, built by deploy/base-images.sh where no image
# registry is reachable: eclipse-zenoh (Python) opening a router session from `-c CONFIG`.
FROM python:3.11-slim
ARG ZENOH_VERSION
RUN pip install --no-cache-dir "eclipse-zenoh==${ZENOH_VERSION}"
COPY zenohd.py /zenohd.py
EXPOSE 7447/tcp
ENTRYPOINT ["python", "/zenohd.py"]
