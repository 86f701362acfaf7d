// Writes tests/data/golden.hgrm with HdrHistogram 2.1.11 (Debian: libhdrhistogram-java):
//   javac -cp /usr/share/java/hdrhistogram.jar HgrmGolden.java
//   java -cp /usr/share/java/hdrhistogram.jar:. HgrmGolden > golden.hgrm
import org.HdrHistogram.Histogram;
public class HgrmGolden {
    public static void main(String[] a) {
        Histogram h = new Histogram(1, 10_000_000_000L, 3);
        for (long v = 1; v <= 10000; v++) h.recordValue(v * 1000 + (v * 7919) % 1000);
        h.outputPercentileDistribution(System.out, 5, 1000.0);
    }
}
